"""The score leaderboard (SPEC §8: learned policies compete against humans).

``GET /api/leaderboard?task=score`` ranks humans (goals in their score sessions from the
standard start locations) and saved policies (goals in their finished field evaluations)
by goals, then fewest attempts, then least time (:mod:`backend.storage.leaderboard`), and
beside them every scope's current crowd policy (``kind`` ``robot``: the crowd trainer's
field test of it, the same 13 start locations; ``docs/crowd.md``); below them the newest
finished shootout challenges, a person against a crowd robot (``shootouts``, newest first,
with the tally of who won: ``shootout_totals``).

Who sees what: any logged-in user (guest or registered) may read it. Registered users
appear under their username, guests as ``guest`` (their generated names say nothing and
are not theirs to publish), policies as ``policy N (kind)`` without their private name. The
viewer's own entry is marked ``you`` and also returned as ``me``, wherever it ranks.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query, Request
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.api.deps import CurrentUser, SessionDep
from backend.api.timestamps import UtcDateTime
from backend.crowd.scope import robot_name
from backend.crowd.versions import current_version
from backend.storage.leaderboard import (
    N_LOCATIONS,
    Standing,
    human_standings,
    policy_standings,
    ranked,
    shootout_rows,
    shootout_totals,
    users_by_id,
)
from backend.storage.models import CrowdVersion, Evaluation, Policy, User, UserKind

router = APIRouter(prefix="/api/leaderboard", tags=["leaderboard"])


class LeaderboardEntry(BaseModel):
    rank: int = Field(description="1 = best; ties in goals, attempts and time share no rank")
    kind: Literal["human", "policy", "robot"] = Field(
        description="robot: a current crowd policy (docs/crowd.md), on its field test"
    )
    name: str
    policy_id: int | None = None
    you: bool = Field(False, description="the viewer's own entry")
    goals: int
    attempts: int
    seconds: float = Field(description="simulated seconds of all attempts")
    locations_scored: int = Field(description="start locations with at least one goal")
    goals_per_location: list[int] = Field(description=f"{N_LOCATIONS} counts, location 1 first")
    attempts_per_location: list[int]


class ShootoutRow(BaseModel):
    """One finished shootout challenge: a person against a crowd robot."""

    id: int
    name: str = Field(description="the person, named as in the entries")
    you: bool
    robot: str
    scope: str
    human_role: Literal["scorer", "goalie"]
    human_points: int
    robot_points: int
    shots: int
    winner: Literal["human", "robot", "draw"]
    finished_at: UtcDateTime | None


class ShootoutTotals(BaseModel):
    human: int = Field(description="shootouts the person won")
    robot: int
    draw: int


class Leaderboard(BaseModel):
    task: Literal["score"]
    locations: int = N_LOCATIONS
    total: int = Field(description="entries before the limit")
    entries: list[LeaderboardEntry]
    me: LeaderboardEntry | None = Field(None, description="the viewer's entry, if any")
    shootouts: list[ShootoutRow] = Field(
        default_factory=list, description="the newest finished shootout challenges"
    )
    shootout_totals: ShootoutTotals = Field(
        default_factory=lambda: ShootoutTotals(human=0, robot=0, draw=0)
    )


def crowd_robots(db: Session) -> dict[int, tuple[str, dict]]:
    """Policy id -> (name, field-test result) of every scope's current crowd policy whose
    field test is of the score game."""
    out: dict[int, tuple[str, dict]] = {}
    for scope in db.scalars(select(CrowdVersion.scope).distinct()):
        v = current_version(db, scope)
        ev = None if v is None or v.evaluation_id is None else db.get(Evaluation, v.evaluation_id)
        if v is None or ev is None or not ev.result or ev.result.get("task") != "score":
            continue
        out[v.policy_id] = (robot_name(scope, v.number), ev.result)
    return out


def _name(s: Standing, users: dict[int, User], policies: dict[int, Policy]) -> str:
    if s.kind == "policy":
        p = policies.get(s.key)
        return f"policy {s.key}" + ("" if p is None else f" ({p.kind})")
    return _person(users.get(s.key))


def _person(u: User | None) -> str:
    return "guest" if u is None or u.kind is UserKind.GUEST else u.username


def shootout_board(db: Session, viewer: User, limit: int) -> list[ShootoutRow]:
    """The newest finished shootouts, the people named as on the board."""
    rows = shootout_rows(db, limit)
    users = users_by_id(db, list({r.user_id for r in rows}))
    return [
        ShootoutRow(
            id=r.id,
            name=_person(users.get(r.user_id)),
            you=r.user_id == viewer.id,
            robot=robot_name(r.scope, r.version_number),
            scope=r.scope,
            human_role=r.human_role,  # type: ignore[arg-type]
            human_points=r.human_points,
            robot_points=r.robot_points,
            shots=len(r.shots),
            winner="human"
            if r.human_points > r.robot_points
            else "robot"
            if r.robot_points > r.human_points
            else "draw",
            finished_at=r.finished_at,
        )
        for r in rows
    ]


@router.get("")
def leaderboard(
    request: Request,
    user: CurrentUser,
    db: SessionDep,
    task: Literal["score"] = Query("score", description="only the score task has one"),
    limit: int = Query(50, ge=1, le=200),
) -> Leaderboard:
    jobs = request.app.state.evaluations.list()
    results = [(j["policy_id"], j["result"]) for j in jobs if j["state"] == "done" and j["result"]]
    robots = crowd_robots(db)
    robot_standings = list(policy_standings([(p, r) for p, (_, r) in robots.items()]).values())
    for s in robot_standings:
        s.kind = "robot"
    standings = ranked(
        [*human_standings(db).values(), *policy_standings(results).values(), *robot_standings]
    )
    humans = [s.key for s in standings if s.kind == "human"]
    users = users_by_id(db, humans)
    pids = [s.key for s in standings if s.kind == "policy"]
    policies = (
        {p.id: p for p in db.scalars(select(Policy).where(Policy.id.in_(pids)))} if pids else {}
    )
    entries = [
        LeaderboardEntry(
            rank=rank,
            kind=s.kind,  # type: ignore[arg-type]
            name=robots[s.key][0] if s.kind == "robot" else _name(s, users, policies),
            policy_id=None if s.kind == "human" else s.key,
            you=s.kind == "human" and s.key == user.id,
            goals=s.goals,
            attempts=s.attempts,
            seconds=round(s.seconds, 2),
            locations_scored=sum(g > 0 for g in s.goals_at),
            goals_per_location=s.goals_at,
            attempts_per_location=s.attempts_at,
        )
        for rank, s in enumerate(standings, start=1)
    ]
    me = next((e for e in entries if e.you), None)
    return Leaderboard(
        task=task,
        total=len(entries),
        entries=entries[:limit],
        me=me,
        shootouts=shootout_board(db, user, min(limit, 50)),
        shootout_totals=ShootoutTotals(**shootout_totals(db)),
    )
