"""Admin-only views: every user and session, per-user reaction lag, a live session's
whole watch view (403 to others)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel, Field
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from backend.api.deps import AdminUser, RegistryDep, SessionDep
from backend.api.ids import Offset, PathRowId
from backend.api.routes.sessions import (
    LearnerHistory,
    LearnerInternals,
    SessionLag,
    SessionOut,
    session_out,
)
from backend.api.routes.users import UserOut
from backend.sessions.live import HISTORY_EVERY_SECONDS, HISTORY_LEN
from backend.storage.lag import LagSummary, UserLag, session_lag, user_lag
from backend.storage.live_snapshots import (
    load_history,
    load_snapshot,
    load_statuses,
    snapshot_age_seconds,
)
from backend.storage.models import PlaySession, SampleRecord, SessionState, User

router = APIRouter(prefix="/api/admin", tags=["admin"])


class Stats(BaseModel):
    users: int
    sessions: int
    live_sessions: int = Field(
        description="live sessions of this process; on an API-only process (RGAME_ROLE=api), "
        "the sessions every shard holds, as the database records them (not ended)"
    )
    samples: int = Field(description="logged ticks in the database")
    samples_pending: int = Field(description="ticks buffered, not yet written")
    flush_errors: int


@router.get("/users")
def users(
    _: AdminUser, db: SessionDep, limit: int = Query(200, ge=1, le=1000), offset: Offset = 0
) -> list[UserOut]:
    rows = db.scalars(select(User).order_by(User.id).limit(limit).offset(offset))
    return [UserOut.of(u) for u in rows]


@router.get("/users/{user_id}/lag")
def lag_of_user(user_id: PathRowId, _: AdminUser, db: SessionDep) -> UserLag:
    if db.get(User, user_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such user")
    return UserLag(**user_lag(db, user_id))


@router.get("/sessions")
def sessions(
    _: AdminUser,
    db: SessionDep,
    registry: RegistryDep,
    limit: int = Query(200, ge=1, le=1000),
    offset: Offset = 0,
) -> list[SessionOut]:
    rows = list(
        db.scalars(select(PlaySession).order_by(PlaySession.id.desc()).limit(limit).offset(offset))
    )
    # sessions ticking in another process: their live figures from its snapshots
    elsewhere = [
        r.id
        for r in rows
        if r.state is not SessionState.ENDED and registry.get(r.public_id) is None
    ]
    snapshots = load_statuses(db, elsewhere)
    return [session_out(r, registry, snapshots.get(r.id)) for r in rows]


@router.get("/stats")
def stats(_: AdminUser, db: SessionDep, registry: RegistryDep) -> Stats:
    return Stats(
        users=db.scalar(select(func.count(User.id))) or 0,
        sessions=db.scalar(select(func.count(PlaySession.id))) or 0,
        live_sessions=(
            len(registry)
            if registry.hosts_sessions
            else db.scalar(
                select(func.count(PlaySession.id)).where(PlaySession.state != SessionState.ENDED)
            )
            or 0
        ),
        samples=db.scalar(select(func.count(SampleRecord.id))) or 0,
        samples_pending=registry.writer.pending,
        flush_errors=registry.flush_errors,
    )


class LiveView(BaseModel):
    """A live session as the dashboard watches it, in one request."""

    session: str
    source: Literal["process", "snapshot"] = Field(
        description="process: this process ticks the session (current figures); snapshot: "
        "the figures its own process published `age_seconds` ago (about once a second)"
    )
    age_seconds: float
    status: dict[str, Any] = Field(description="as `live` in GET /api/sessions/{id}")
    lag: SessionLag
    learner: LearnerInternals
    history: LearnerHistory


def _stored_lag(db: Session, row_id: int) -> LagSummary:
    return LagSummary(**session_lag(db, row_id))


def _remote_view(db: Session, row: PlaySession, history: int) -> LiveView | None:
    snap = load_snapshot(db, row.id)
    if snap is None:
        return None
    return LiveView(
        session=row.public_id,
        source="snapshot",
        age_seconds=snapshot_age_seconds(snap),
        status=snap.status,
        lag=SessionLag(
            session=row.public_id, stored=_stored_lag(db, row.id), live=LagSummary(**snap.lag)
        ),
        learner=LearnerInternals(**snap.learner),
        history=LearnerHistory(
            kind=row.learner_kind,
            every_seconds=HISTORY_EVERY_SECONDS,
            entries=load_history(db, row.id, history),
        ),
    )


@router.get("/sessions/{session_id}/live", responses={404: {}, 409: {}})
async def live_view(
    session_id: str,
    _: AdminUser,
    db: SessionDep,
    registry: RegistryDep,
    history: int = Query(HISTORY_LEN, ge=0, le=HISTORY_LEN, description="newest entries"),
) -> LiveView:
    """A live session's status, reaction lag, learner internals and learner history: from
    this process if it ticks the session, else from the snapshot the session's process
    publishes (``source``), so the dashboard never reaches into a process with ticking
    sessions. 409 when the session is not live (or its process has published nothing)."""
    row = await run_in_threadpool(
        db.scalar, select(PlaySession).where(PlaySession.public_id == session_id[:64])
    )
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such session")
    live = registry.get(row.public_id)
    if live is None or live.state is SessionState.ENDED:
        view = await run_in_threadpool(_remote_view, db, row, history)
        if view is None:
            raise HTTPException(status.HTTP_409_CONFLICT, "the session is not live")
        return view
    learner = await live.learner_introspect()
    entries = live.learner_history()
    stored = await run_in_threadpool(_stored_lag, db, row.id)
    return LiveView(
        session=row.public_id,
        source="process",
        age_seconds=0.0,
        status=live.status(),
        lag=SessionLag(session=row.public_id, stored=stored, live=LagSummary(**live.lag_stats())),
        learner=LearnerInternals(**{"kind": live.spec.learner_kind, **learner}),
        history=LearnerHistory(
            kind=live.spec.learner_kind,
            every_seconds=live.history_every_seconds,
            entries=entries[len(entries) - history :] if history else [],
        ),
    )
