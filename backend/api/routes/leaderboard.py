"""The score leaderboard (SPEC §8: learned policies compete against humans).

``GET /api/leaderboard?task=score`` ranks humans (goals in their score sessions from the
standard start locations) and saved policies (goals in their finished field evaluations)
by goals, then fewest attempts, then least time (:mod:`backend.storage.leaderboard`).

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

from backend.api.deps import CurrentUser, SessionDep
from backend.storage.leaderboard import (
    N_LOCATIONS,
    Standing,
    human_standings,
    policy_standings,
    ranked,
    users_by_id,
)
from backend.storage.models import Policy, User, UserKind

router = APIRouter(prefix="/api/leaderboard", tags=["leaderboard"])


class LeaderboardEntry(BaseModel):
    rank: int = Field(description="1 = best; ties in goals, attempts and time share no rank")
    kind: Literal["human", "policy"]
    name: str
    policy_id: int | None = None
    you: bool = Field(False, description="the viewer's own entry")
    goals: int
    attempts: int
    seconds: float = Field(description="simulated seconds of all attempts")
    locations_scored: int = Field(description="start locations with at least one goal")
    goals_per_location: list[int] = Field(description=f"{N_LOCATIONS} counts, location 1 first")
    attempts_per_location: list[int]


class Leaderboard(BaseModel):
    task: Literal["score"]
    locations: int = N_LOCATIONS
    total: int = Field(description="entries before the limit")
    entries: list[LeaderboardEntry]
    me: LeaderboardEntry | None = Field(None, description="the viewer's entry, if any")


def _name(s: Standing, users: dict[int, User], policies: dict[int, Policy]) -> str:
    if s.kind == "policy":
        p = policies.get(s.key)
        return f"policy {s.key}" + ("" if p is None else f" ({p.kind})")
    u = users.get(s.key)
    if u is None or u.kind is UserKind.GUEST:
        return "guest"
    return u.username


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
    standings = ranked([*human_standings(db).values(), *policy_standings(results).values()])
    humans = [s.key for s in standings if s.kind == "human"]
    users = users_by_id(db, humans)
    pids = [s.key for s in standings if s.kind == "policy"]
    policies = (
        {p.id: p for p in db.scalars(select(Policy).where(Policy.id.in_(pids)))} if pids else {}
    )
    entries = [
        LeaderboardEntry(
            rank=rank,
            kind="human" if s.kind == "human" else "policy",
            name=_name(s, users, policies),
            policy_id=s.key if s.kind == "policy" else None,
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
    return Leaderboard(task=task, total=len(entries), entries=entries[:limit], me=me)
