"""Admin-only views: every user and session, per-user reaction lag (403 to others)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel, Field
from sqlalchemy import func, select

from backend.api.deps import AdminUser, RegistryDep, SessionDep
from backend.api.ids import Offset, PathRowId
from backend.api.routes.sessions import SessionOut, session_out
from backend.api.routes.users import UserOut
from backend.storage.lag import UserLag, user_lag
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
    rows = db.scalars(
        select(PlaySession).order_by(PlaySession.id.desc()).limit(limit).offset(offset)
    )
    return [session_out(r, registry) for r in rows]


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
