"""Admin: demonstrators with what they contributed and how reliably it arrived.

Per user with sessions: sessions, logged ticks, ticks their demonstration was applied
(``demonstrated``, the samples a learner could learn from), interventions (they overrode a
confident learner), reaction lag (:mod:`backend.storage.lag`) and ``reliability`` — the
share of their actions that arrived in time for the tick of the frame they answered
(lag 0). It measures the demonstrator's link and reaction, not the quality of their play.

``demonstration_reliability`` judges the play itself, from the logged demonstrations alone
(:mod:`backend.crowd.reliability`): per platform and task, each demonstrator's actions are
compared with what a model of everybody else's demonstrations does in the same
perceptions, re-aligned to the frames they answered (:mod:`backend.storage.demonstrations`).
``value`` is in (0, 1] (1: as consistent with the crowd as its better half), ``noise_var``
the estimated squared action error per dimension ([-1, 1] units), ``task`` the group it was
judged in (the one with most of the user's demonstrations). It is null for a user with fewer
than :data:`MIN_PAIRS` demonstrated frames, or alone in their task. To stay cheap only the
newest :data:`PAIRS_PER_SESSION` frames of each session are read.

The route is a plain ``def``: FastAPI runs it, queries and estimate included, in its
thread pool, never on the event loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, Field
from sqlalchemy import case, func, select
from sqlalchemy.orm import Session

from backend.api.deps import AdminUser, SessionDep
from backend.crowd.reliability import estimate_reliability
from backend.protocol import Source
from backend.sessions.factory import platform_spaces
from backend.storage.demonstrations import load_demonstrations
from backend.storage.lag import LagSummary, lag_summary, reaction_lags
from backend.storage.models import PlaySession, SampleRecord, User

router = APIRouter(prefix="/api/admin/demonstrators", tags=["admin"])

MIN_PAIRS = 30
"""Fewest demonstrated frames for a data-based reliability estimate (about a second)."""
PAIRS_PER_SESSION = 600
"""Newest demonstrated frames read per session for the estimate (20 s of play)."""


class DemonstrationReliability(BaseModel):
    value: float = Field(description="in (0, 1]: 1 is as consistent as the crowd's better half")
    noise_var: float = Field(description="estimated squared action error per dimension")
    task: str = Field(description="the platform/task group it was judged in")
    samples: int


class Demonstrator(BaseModel):
    user_id: int
    username: str
    kind: str
    role: str
    sessions: int
    samples: int
    demonstrated: int = Field(description="ticks their demonstration was applied")
    interventions: int
    lag: LagSummary
    reliability: float | None = Field(description="share of actions with lag 0")
    demonstration_reliability: DemonstrationReliability | None


def demonstration_reliability(db: Session) -> dict[int, dict[str, Any]]:
    """The data-based reliability of each user who can be judged (see module docstring)."""
    groups = db.execute(
        select(PlaySession.platform, PlaySession.task).where(PlaySession.user_id.is_not(None))
    ).all()
    best: dict[int, dict[str, Any]] = {}
    for platform, task in sorted(set(groups), key=str):
        log = load_demonstrations(
            db.get_bind(),
            platform=platform,
            task=task,
            max_pairs_per_session=PAIRS_PER_SESSION,
        )
        if log is None:
            continue
        counts = log.counts()
        keep = np.isin(log.users, [u for u, n in counts.items() if n >= MIN_PAIRS and u >= 0])
        if len(np.unique(log.users[keep])) < 2:
            continue
        perception, actuation = platform_spaces(platform)
        est = estimate_reliability(
            perception.to_unit(log.perceptions[keep]),
            actuation.to_unit(log.actions[keep]),
            log.users[keep],
            centers=100,
            max_per_demonstrator=1000,
        )
        name = platform if task is None else f"{platform}/{task}"
        for uid, v, r, n in zip(
            est.demonstrators, est.noise_var, est.reliability, est.samples, strict=True
        ):
            if int(uid) in best and best[int(uid)]["samples"] >= n:
                continue
            best[int(uid)] = {
                "value": round(float(r), 4),
                "noise_var": round(float(v), 6),
                "task": name,
                "samples": int(n),
            }
    return best


@router.get("")
def demonstrators(
    _: AdminUser, db: SessionDep, limit: int = Query(100, ge=1, le=1000)
) -> list[Demonstrator]:
    """Users with sessions, most demonstrated samples first."""
    demonstrated = func.sum(case((SampleRecord.source == Source.DEMONSTRATOR, 1), else_=0))
    interventions = func.sum(case((SampleRecord.intervention.is_(True), 1), else_=0))
    counts = {
        uid: (int(n or 0), int(d or 0), int(i or 0))
        for uid, n, d, i in db.execute(
            select(PlaySession.user_id, func.count(SampleRecord.id), demonstrated, interventions)
            .join(SampleRecord, SampleRecord.session_id == PlaySession.id)
            .group_by(PlaySession.user_id)
        )
    }
    sessions: dict[int, list[int]] = {}
    for sid, uid in db.execute(select(PlaySession.id, PlaySession.user_id)):
        if uid is not None:
            sessions.setdefault(uid, []).append(sid)
    judged = demonstration_reliability(db)
    out = []
    for user in db.scalars(select(User).where(User.id.in_(list(sessions)))):
        n, d, i = counts.get(user.id, (0, 0, 0))
        lag = lag_summary(reaction_lags(db, sessions[user.id]))
        out.append(
            {
                "user_id": user.id,
                "username": user.username,
                "kind": user.kind.value,
                "role": user.role.value,
                "sessions": len(sessions[user.id]),
                "samples": n,
                "demonstrated": d,
                "interventions": i,
                "lag": lag,
                "reliability": None if lag["n"] == 0 else 1 - lag["late"] / lag["n"],
                "demonstration_reliability": judged.get(user.id),
            }
        )
    out.sort(key=lambda r: (-r["demonstrated"], r["user_id"]))
    return [Demonstrator.model_validate(r) for r in out[:limit]]
