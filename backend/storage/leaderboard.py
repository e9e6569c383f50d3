"""The score leaderboard: humans' goals from the field-test start locations, and policies'
goals in their field tests, ranked the same way.

A human's attempt is an ended episode of a session they demonstrated (``demonstrator =
"human"``) on the AIBO score tasks (``ugs``, ``mgs``) that started at one of the standard
start locations (``Episode.start["start_location"]``, the 1-based location the episode
used, as everywhere; rows written before locations were 1-based carry the 0-based
``"location"`` or only ``"start"``, the requested 0-based index). It is a goal when the
episode's verdict ``success`` is true (a shootout challenge's session is not an attempt:
it plays against a crowd robot, see :func:`shootout_rows`). A policy's attempts are the
trials of its field evaluations on the score task. Both are ranked by goals (more first),
then attempts (fewer first), then the seconds the attempts took (fewer first).

Pure aggregation over rows; the API route decides who sees which names.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.storage.models import Episode, PlaySession, Shootout, ShootoutState, User

SCORE_TASKS = ("ugs", "mgs")
N_LOCATIONS = 13
TICK_HZ = 30.0  # the AIBO simulator's rate


@dataclass
class Standing:
    """One competitor's tally: goals and attempts per 1-based location, and the time."""

    kind: str  # "human" or "policy"
    key: int  # user id or policy id
    goals_at: list[int] = field(default_factory=lambda: [0] * N_LOCATIONS)
    attempts_at: list[int] = field(default_factory=lambda: [0] * N_LOCATIONS)
    seconds: float = 0.0

    def add(self, location: int, goal: bool, seconds: float) -> None:
        """Count one attempt at 1-based ``location``."""
        self.attempts_at[location - 1] += 1
        self.goals_at[location - 1] += int(goal)
        self.seconds += max(0.0, seconds)

    @property
    def goals(self) -> int:
        return sum(self.goals_at)

    @property
    def attempts(self) -> int:
        return sum(self.attempts_at)

    def sort_key(self) -> tuple[int, int, float, str, int]:
        return (-self.goals, self.attempts, self.seconds, self.kind, self.key)


def episode_location(start: Any) -> int | None:
    """The 1-based start location of an episode's ``start`` document, or None."""
    if not isinstance(start, dict):
        return None
    if "start_location" in start:
        loc, first = start["start_location"], 1
    else:  # an older row: 0-based
        loc, first = start.get("location", start.get("start")), 0
    if isinstance(loc, bool) or not isinstance(loc, int) or not 0 <= loc - first < N_LOCATIONS:
        return None
    return loc - first + 1


def human_standings(db: Session) -> dict[int, Standing]:
    """Per user id: the ended score episodes they played from a standard location."""
    rows = db.execute(
        select(
            PlaySession.user_id,
            Episode.start,
            Episode.success,
            Episode.start_tick,
            Episode.end_tick,
        )
        .join(PlaySession, Episode.session_id == PlaySession.id)
        .where(
            PlaySession.user_id.is_not(None),
            PlaySession.platform == "aibo",
            PlaySession.task.in_(SCORE_TASKS),
            PlaySession.demonstrator == "human",
            Episode.success.is_not(None),
            PlaySession.id.not_in(
                select(Shootout.session_id).where(Shootout.session_id.is_not(None))
            ),
        )
    )
    out: dict[int, Standing] = {}
    for user_id, start, success, t0, t1 in rows:
        loc = episode_location(start)
        if loc is None:
            continue
        ticks = 0 if t1 is None else t1 - t0 + 1
        out.setdefault(user_id, Standing("human", user_id)).add(loc, bool(success), ticks / TICK_HZ)
    return out


def policy_standings(results: Iterable[tuple[int, dict[str, Any]]]) -> dict[int, Standing]:
    """Per policy id: the trials of its finished score field tests (``(policy_id,
    FieldTestResult.to_dict())`` pairs); other tasks are skipped."""
    out: dict[int, Standing] = {}
    for policy_id, result in results:
        if result.get("task") != "score":
            continue
        s = out.setdefault(policy_id, Standing("policy", policy_id))
        for t in result.get("trials", []):
            loc = int(t["location"])
            if 1 <= loc <= N_LOCATIONS:
                s.add(loc, bool(t["success"]), int(t["ticks"]) / TICK_HZ)
    return out


def ranked(standings: Iterable[Standing]) -> list[Standing]:
    """Competitors with at least one attempt, best first."""
    return sorted((s for s in standings if s.attempts), key=Standing.sort_key)


def users_by_id(db: Session, ids: Iterable[int]) -> dict[int, User]:
    """The users with these ids."""
    ids = list(ids)
    if not ids:
        return {}
    return {u.id: u for u in db.scalars(select(User).where(User.id.in_(ids)))}


def shootout_rows(db: Session, limit: int) -> list[Shootout]:
    """The newest finished shootout challenges (person against crowd robot), newest
    first."""
    return list(
        db.scalars(
            select(Shootout)
            .where(Shootout.state == ShootoutState.FINISHED)
            .order_by(Shootout.finished_at.desc(), Shootout.id.desc())
            .limit(limit)
        )
    )


def shootout_totals(db: Session) -> dict[str, int]:
    """Finished shootouts won by the person, by the robot, and drawn."""
    out = {"human": 0, "robot": 0, "draw": 0}
    rows = db.execute(
        select(Shootout.human_points, Shootout.robot_points).where(
            Shootout.state == ShootoutState.FINISHED
        )
    )
    for h, r in rows:
        out["human" if h > r else "robot" if r > h else "draw"] += 1
    return out
