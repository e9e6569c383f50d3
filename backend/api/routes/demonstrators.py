"""Admin: demonstrators with what they contributed and how reliably it arrived.

Per user with sessions: sessions, logged ticks, ticks their demonstration was applied
(``demonstrated``, the samples a learner could learn from), interventions (they overrode a
confident learner), reaction lag (:mod:`backend.storage.lag`) and ``reliability`` — the
share of their actions that arrived in time for the tick of the frame they answered
(lag 0). It measures the demonstrator's link and reaction, not the quality of their play.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query
from sqlalchemy import case, func, select

from backend.api.deps import AdminUser, SessionDep
from backend.protocol import Source
from backend.storage.lag import lag_summary, reaction_lags
from backend.storage.models import PlaySession, SampleRecord, User

router = APIRouter(prefix="/api/admin/demonstrators", tags=["admin"])


@router.get("")
def demonstrators(
    _: AdminUser, db: SessionDep, limit: int = Query(100, ge=1, le=1000)
) -> list[dict[str, Any]]:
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
            }
        )
    out.sort(key=lambda r: (-r["demonstrated"], r["user_id"]))
    return out[:limit]
