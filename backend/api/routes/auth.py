"""Accounts: guest tokens, registration, login, logout and password change (JSON bodies,
bearer tokens back).

Login, registration and guest creation are rate-limited per client address (login also per
account, counting failures only; ``backend/api/rate_limits.py``): over the limit the answer
is 429 with ``Retry-After`` (seconds) and a ``detail`` saying which limit and how long to
wait. Logout and password change revoke every token the user holds
(``backend/api/accounts.py``).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response, status
from pydantic import BaseModel, Field

from backend.api import accounts
from backend.api.deps import ClientAddress, CurrentUser, SessionDep, SettingsDep
from backend.api.errors import unprocessable
from backend.api.rate_limits import AuthRateLimits, Refusal
from backend.api.routes.users import UserOut
from backend.storage.models import UserKind

router = APIRouter(prefix="/api/auth", tags=["auth"])

Password = Field(min_length=8, max_length=256)


class Credentials(BaseModel):
    username: str = Field(min_length=3, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    password: str = Password


class PasswordChange(BaseModel):
    current_password: str = Field(min_length=1, max_length=256)
    new_password: str = Password


class TokenOut(BaseModel):
    access_token: str
    token_type: str = "bearer"
    user: UserOut


# In the OpenAPI schema, so clients (and schema-driven fuzzers) know the answer exists.
RATE_LIMITED: dict[int | str, dict[str, Any]] = {
    429: {
        "description": "Over a rate limit: wait the `Retry-After` seconds",
        "headers": {"Retry-After": {"schema": {"type": "integer"}}},
    }
}


def _limits(request: Request) -> AuthRateLimits:
    return request.app.state.rate_limits  # made by the app's lifespan


def _too_many(refusal: Refusal) -> HTTPException:
    return HTTPException(
        status.HTTP_429_TOO_MANY_REQUESTS,
        refusal.message,
        {"Retry-After": str(refusal.retry_after)},
    )


@router.post("/guest", status_code=status.HTTP_201_CREATED, responses=RATE_LIMITED)
def guest(request: Request, ip: ClientAddress, db: SessionDep, settings: SettingsDep) -> TokenOut:
    """A new guest account and its token (keep it to rejoin your sessions)."""
    if (refusal := _limits(request).guest(ip)) is not None:
        raise _too_many(refusal)
    user = accounts.create_guest(db)
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))


@router.post("/register", status_code=status.HTTP_201_CREATED, responses=RATE_LIMITED)
def register(
    body: Credentials, request: Request, ip: ClientAddress, db: SessionDep, settings: SettingsDep
) -> TokenOut:
    if body.username.startswith("guest-"):
        raise unprocessable("'guest-' names are reserved", "username")
    if (refusal := _limits(request).register(ip)) is not None:
        raise _too_many(refusal)
    try:
        user = accounts.register(db, body.username, body.password)
    except accounts.UsernameTakenError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))


@router.post("/login", responses=RATE_LIMITED)
def login(
    body: Credentials, request: Request, ip: ClientAddress, db: SessionDep, settings: SettingsDep
) -> TokenOut:
    limits = _limits(request)
    attempt = limits.begin_login(ip, body.username)
    if isinstance(attempt, Refusal):
        raise _too_many(attempt)
    user = accounts.authenticate(db, body.username, body.password)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    limits.login_succeeded(attempt)
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(user: CurrentUser, db: SessionDep) -> Response:
    """Revoke every token of the caller (all devices). A guest who logs out cannot come
    back: the token was the only key to the guest account."""
    accounts.revoke_tokens(db, user)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/password", responses=RATE_LIMITED)
def change_password(
    body: PasswordChange,
    request: Request,
    ip: ClientAddress,
    user: CurrentUser,
    db: SessionDep,
    settings: SettingsDep,
) -> TokenOut:
    """Set a new password (the current one is required, under the login limits: a stolen
    token must not become a password oracle); every older token is revoked and a new one
    comes back. Guests have no password (409)."""
    if user.kind is UserKind.GUEST:
        raise HTTPException(status.HTTP_409_CONFLICT, "guests have no password; register")
    limits = _limits(request)
    attempt = limits.begin_login(ip, user.username)
    if isinstance(attempt, Refusal):
        raise _too_many(attempt)
    try:
        accounts.change_password(db, user, body.current_password, body.new_password)
    except accounts.WrongPasswordError as exc:
        raise HTTPException(status.HTTP_403_FORBIDDEN, str(exc)) from None
    limits.login_succeeded(attempt)
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))
