"""Users: my profile and reaction-lag figures over my sessions; the list of all users and
one user's profile for admins (403 to others)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query, status
from pydantic import BaseModel
from sqlalchemy import select

from backend.api.deps import AdminUser, CurrentUser, SessionDep
from backend.api.ids import Offset, PathRowId
from backend.api.timestamps import UtcDateTime
from backend.storage.lag import UserLag, user_lag
from backend.storage.models import User

router = APIRouter(prefix="/api/users", tags=["users"])


class UserOut(BaseModel):
    id: int
    username: str
    kind: str
    role: str
    created_at: UtcDateTime | None = None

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
def my_lag(user: CurrentUser, db: SessionDep) -> UserLag:
    """Reaction lag (frames) over all of my sessions: n, late, p50/p95/p99, mean, max."""
    return UserLag(**user_lag(db, user.id))


@router.get("")
def list_users(
    _: AdminUser, db: SessionDep, limit: int = Query(200, ge=1, le=1000), offset: Offset = 0
) -> list[UserOut]:
    """Every user, oldest first (admin only)."""
    return [
        UserOut.of(u)
        for u in db.scalars(select(User).order_by(User.id).limit(limit).offset(offset))
    ]


@router.get("/{user_id}")
def get_user(user_id: PathRowId, _: AdminUser, db: SessionDep) -> UserOut:
    user = db.get(User, user_id)
    if user is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such user")
    return UserOut.of(user)
