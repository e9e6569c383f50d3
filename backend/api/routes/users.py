"""The current user: profile and reaction-lag figures over their sessions."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel

from backend.api.deps import CurrentUser, SessionDep
from backend.storage.lag import user_lag
from backend.storage.models import User

router = APIRouter(prefix="/api/users", tags=["users"])


class UserOut(BaseModel):
    id: int
    username: str
    kind: str
    role: str
    created_at: datetime | None = None

    @classmethod
    def of(cls, u: User) -> UserOut:
        return cls(
            id=u.id,
            username=u.username,
            kind=u.kind.value,
            role=u.role.value,
            created_at=u.created_at,
        )


@router.get("/me")
def me(user: CurrentUser) -> UserOut:
    return UserOut.of(user)


@router.get("/me/lag")
def my_lag(user: CurrentUser, db: SessionDep) -> dict[str, Any]:
    """Reaction lag (frames) over all of my sessions: n, late, p50/p95/p99, mean, max."""
    return user_lag(db, user.id)
