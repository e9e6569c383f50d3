"""Reaction lag from the per-tick log (thesis §3.4, SPEC §2 synchrony).

A demonstrator's action answering frame f is first applied at some tick t ≥ f (then held);
its reaction lag is ``t - f`` frames. From the ``samples`` table that is, per session and
per distinct ``frame_answered``, ``min(tick) - frame_answered``. Lag 0 means the action
arrived before the tick of the frame it answered; anything more is *late*.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel, Field
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.storage.models import PlaySession, SampleRecord


class LagSummary(BaseModel):
    """What :func:`lag_summary` returns (the percentiles are None when ``n`` is 0)."""

    n: int = Field(description="actions applied (distinct frames answered)")
    late: int = Field(description="of them applied after the tick of their frame (lag > 0)")
    p50: float | None
    p95: float | None
    p99: float | None
    mean: float | None
    max: int | None


class UserLag(LagSummary):
    """:func:`user_lag`: the summary over all of a user's sessions."""

    sessions: int


def lag_summary(lags: Sequence[int] | np.ndarray) -> dict[str, Any]:
    """Count, late count, p50/p95/p99, mean and max of reaction lags in frames."""
    a = np.asarray(lags, dtype=float)
    if a.size == 0:
        return {"n": 0, "late": 0, "p50": None, "p95": None, "p99": None, "mean": None, "max": None}
    p50, p95, p99 = (float(v) for v in np.percentile(a, [50, 95, 99]))
    return {
        "n": int(a.size),
        "late": int(np.sum(a > 0)),
        "p50": p50,
        "p95": p95,
        "p99": p99,
        "mean": float(a.mean()),
        "max": int(a.max()),
    }


def reaction_lags(db: Session, session_ids: Sequence[int]) -> np.ndarray:
    """Reaction lags (frames) of every action applied in the given sessions."""
    if not session_ids:
        return np.zeros(0, dtype=int)
    first = (
        select(func.min(SampleRecord.tick) - SampleRecord.frame_answered)
        .where(SampleRecord.session_id.in_(list(session_ids)))
        .where(SampleRecord.frame_answered.is_not(None))
        .group_by(SampleRecord.session_id, SampleRecord.frame_answered)
    )
    return np.fromiter((int(v) for v in db.scalars(first)), dtype=int)


def session_lag(db: Session, session_id: int) -> dict[str, Any]:
    return lag_summary(reaction_lags(db, [session_id]))


def user_lag(db: Session, user_id: int) -> dict[str, Any]:
    ids = list(db.scalars(select(PlaySession.id).where(PlaySession.user_id == user_id)))
    out = lag_summary(reaction_lags(db, ids))
    out["sessions"] = len(ids)
    return out
