"""FastAPI dependencies as ``Annotated`` aliases: the database session, settings, the
session registry, the current user (bearer token), the admin gate, the client address, and
the ownership checks of sessions and policies.

Authorisation, everywhere: no token or a bad, expired or revoked one is 401; a valid token
without the admin role on an admin route is 403; another user's session or policy is 404,
the same answer as one that does not exist. The role comes from the database row, never from
the token. ``tests/test_security_matrix.py`` checks every route against these rules.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Response, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import ColumnElement, or_, select, true
from sqlalchemy.orm import Session

from backend.api.accounts import user_for_token
from backend.core.config import Settings
from backend.core.security import TokenError
from backend.sessions.registry import SessionRegistry
from backend.storage.models import (
    Participant,
    ParticipantTrial,
    PlaySession,
    Policy,
    Role,
    Study,
    User,
    UserKind,
)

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


REPLICA_COOKIE = "rgame_replica"
"""The cookie that names the replica holding the client's live session (the proxy routes
requests that name no session by it: ``deploy/nginx.conf``)."""


def set_replica_cookie(response: Response, settings: Settings) -> None:
    """Send :data:`REPLICA_COOKIE` naming this process (nothing when it is the only one)."""
    if settings.replica_id and settings.role != "api":
        response.set_cookie(
            REPLICA_COOKIE, settings.replica_id, max_age=86_400, httponly=True, samesite="lax"
        )


def stick_to_replica(request: Request, response: Response, settings: SettingsDep) -> None:
    """Router dependency: a flow whose later requests need this process's live session
    (a study participant's trials) is pinned to it by the cookie from its first request."""
    if request.cookies.get(REPLICA_COOKIE) != settings.replica_id:
        set_replica_cookie(response, settings)


def client_address(request: Request) -> str:
    """The client's IP address as the server sees it (behind a reverse proxy, run uvicorn
    with ``--forwarded-allow-ips`` so that this is the client's, not the proxy's)."""
    return request.client.host if request.client is not None else "unknown"


ClientAddress = Annotated[str, Depends(client_address)]


def is_study_participant(db: Session, user: User) -> bool:
    """Whether ``user`` is the guest account behind a crowd-study participant. Its
    sessions are the study's trials: it reaches them only through ``/api/participate``
    and the websocket, never the session routes, which show the learner, τ and seed a
    participant must not see."""
    return user.kind is UserKind.GUEST and (
        db.scalar(select(Participant.id).where(Participant.user_id == user.id)) is not None
    )


def owned_session(db: Session, user: User, public_id: str) -> PlaySession:
    """The session row if ``user`` owns it (or is an admin); 404 otherwise.

    Another user's session is "no such session" too, not 403: the answer must not tell
    which ids exist. A study participant's trials are 404 to them as well
    (:func:`is_study_participant`).
    """
    row = db.scalar(select(PlaySession).where(PlaySession.public_id == public_id))
    if row is None or (row.user_id != user.id and user.role is not Role.ADMIN):
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such session")
    if user.role is not Role.ADMIN and is_study_participant(db, user):
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such session")
    return row


def policies_visible_to(user: User) -> ColumnElement[bool]:
    """Which policies ``user`` may see, as a condition on ``Policy``: every one for an
    admin; otherwise those learned in ``user``'s own sessions and in the trials of the
    studies ``user`` runs (a researcher reuses a participant's learner, e.g. as a later
    study's start)."""
    if user.role is Role.ADMIN:
        return true()
    own = select(PlaySession.id).where(PlaySession.user_id == user.id)
    studied = (
        select(ParticipantTrial.session_id)
        .join(Participant, Participant.id == ParticipantTrial.participant_id)
        .join(Study, Study.id == Participant.study_id)
        .where(Study.owner_id == user.id, ParticipantTrial.session_id.is_not(None))
    )
    return or_(Policy.session_id.in_(own), Policy.session_id.in_(studied))


def visible_policy(db: Session, user: User, policy_id: int) -> Policy:
    """The saved policy if ``user`` may see it (:func:`policies_visible_to`); 404
    otherwise, also for another user's (policy ids are sequential: a 403 would tell how
    many there are)."""
    p = db.scalar(select(Policy).where(Policy.id == policy_id, policies_visible_to(user)))
    if p is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such policy")
    return p
