"""FastAPI dependencies as ``Annotated`` aliases: the database session, settings, the
session registry, the current user (bearer token) and the admin gate."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.api.accounts import user_for_token
from backend.core.config import Settings
from backend.core.security import TokenError
from backend.sessions.registry import SessionRegistry
from backend.storage.models import PlaySession, Role, User

_bearer = HTTPBearer(auto_error=False)


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.sessionmaker() as db:
        yield db


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_registry(request: Request) -> SessionRegistry:
    return request.app.state.registry


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
RegistryDep = Annotated[SessionRegistry, Depends(get_registry)]


def get_current_user(
    db: SessionDep,
    settings: SettingsDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> User:
    if creds is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, "missing bearer token", {"WWW-Authenticate": "Bearer"}
        )
    try:
        return user_for_token(db, creds.credentials, settings)
    except TokenError as exc:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, str(exc), {"WWW-Authenticate": "Bearer"}
        ) from None


CurrentUser = Annotated[User, Depends(get_current_user)]


def get_admin(user: CurrentUser) -> User:
    if user.role is not Role.ADMIN:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "admin role required")
    return user


AdminUser = Annotated[User, Depends(get_admin)]


def owned_session(db: Session, user: User, public_id: str) -> PlaySession:
    """The session row if ``user`` owns it (or is an admin); 404 / 403 otherwise."""
    row = db.scalar(select(PlaySession).where(PlaySession.public_id == public_id))
    if row is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such session")
    if row.user_id != user.id and user.role is not Role.ADMIN:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "not your session")
    return row
