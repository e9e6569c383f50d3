"""Accounts: guest tokens, registration and login (JSON bodies, bearer tokens back)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from backend.api import accounts
from backend.api.deps import SessionDep, SettingsDep
from backend.api.routes.users import UserOut

router = APIRouter(prefix="/api/auth", tags=["auth"])


class Credentials(BaseModel):
    username: str = Field(min_length=3, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    password: str = Field(min_length=8, max_length=256)


class TokenOut(BaseModel):
    access_token: str
    token_type: str = "bearer"
    user: UserOut


@router.post("/guest", status_code=status.HTTP_201_CREATED)
def guest(db: SessionDep, settings: SettingsDep) -> TokenOut:
    """A new guest account and its token (keep it to rejoin your sessions)."""
    user = accounts.create_guest(db)
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))


@router.post("/register", status_code=status.HTTP_201_CREATED)
def register(body: Credentials, db: SessionDep, settings: SettingsDep) -> TokenOut:
    if body.username.startswith("guest-"):
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, "'guest-' names are reserved")
    try:
        user = accounts.register(db, body.username, body.password)
    except accounts.UsernameTakenError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))


@router.post("/login")
def login(body: Credentials, db: SessionDep, settings: SettingsDep) -> TokenOut:
    user = accounts.authenticate(db, body.username, body.password)
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    return TokenOut(access_token=accounts.issue_token(user, settings), user=UserOut.of(user))
