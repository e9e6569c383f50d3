"""Account operations shared by the auth routes, the websocket and start-up: guests,
registration, login, token issue/verification and revocation, password change, and the
bootstrap admin.

Revocation: every token carries its user's ``token_version`` (claim ``ver``);
:func:`revoke_tokens` (logout, password change) bumps the column, and :func:`user_for_token`
refuses a token whose version is not the row's current one. So a token used after its
user logged out or changed the password is refused everywhere (REST and websocket), with
no denylist to grow; the cost is that logout ends every device's login, not just one.
"""

from __future__ import annotations

import logging
import os
import secrets
import sys
from datetime import UTC, datetime

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.core.security import (
    TokenClaims,
    TokenError,
    create_token,
    decode_token,
    generate_password,
    hash_password,
    needs_rehash,
    verify_dummy,
    verify_password,
)
from backend.storage.models import Role, User, UserKind

log = logging.getLogger(__name__)


def issue_token(user: User, settings: Settings) -> str:
    return create_token(
        user.id,
        user.role.value,
        user.kind.value,
        settings.secret_key.get_secret_value(),
        version=user.token_version,
    )


def user_for_token(db: Session, token: str, settings: Settings) -> User:
    """The user a valid, unrevoked token names.

    Raises
    ------
    TokenError
        Bad or expired token, its user no longer exists, or the token was revoked (issued
        before the user's last logout or password change).
    """
    claims: TokenClaims = decode_token(token, settings.secret_key.get_secret_value())
    user = db.get(User, claims.user_id)
    if user is None:
        raise TokenError("token names no user")
    if claims.version != user.token_version:
        raise TokenError("token revoked (logged out or password changed)")
    return user


def revoke_tokens(db: Session, user: User) -> None:
    """Refuse every token ``user`` holds now (logout everywhere)."""
    # one UPDATE, so two concurrent logouts both count and no bump is lost
    db.execute(update(User).where(User.id == user.id).values(token_version=User.token_version + 1))
    db.commit()
    db.refresh(user)


class WrongPasswordError(ValueError):
    pass


def change_password(db: Session, user: User, current: str, new: str) -> None:
    """Set a new password after checking the current one; revokes every older token.

    Raises
    ------
    WrongPasswordError
        ``current`` is not the user's password (guests have none).
    """
    if not verify_password(current, user.password_hash):
        raise WrongPasswordError("the current password is wrong")
    user.password_hash = hash_password(new)
    db.commit()
    revoke_tokens(db, user)


def create_guest(db: Session) -> User:
    user = User(username=f"guest-{secrets.token_hex(6)}", kind=UserKind.GUEST)
    db.add(user)
    db.commit()
    return user


class UsernameTakenError(ValueError):
    pass


def register(db: Session, username: str, password: str) -> User:
    if db.scalar(select(User.id).where(User.username == username)) is not None:
        raise UsernameTakenError(f"username {username!r} is taken")
    user = User(username=username, kind=UserKind.REGISTERED, password_hash=hash_password(password))
    db.add(user)
    db.commit()
    return user


def authenticate(db: Session, username: str, password: str) -> User | None:
    """The user if the password matches (argon2 verify), else None.

    A name that does not exist, or a guest (no password), costs one argon2 verification of
    a dummy hash, as a real account does: the answer's timing does not reveal which names
    exist. A hash made with older parameters is replaced on a successful login.
    """
    user = db.scalar(select(User).where(User.username == username))
    if user is None or not user.password_hash:
        verify_dummy(password)
        return None
    if not verify_password(password, user.password_hash):
        return None
    if needs_rehash(user.password_hash):
        user.password_hash = hash_password(password)
    user.last_seen_at = datetime.now(UTC)
    db.commit()
    return user


def ensure_admin(db: Session, settings: Settings) -> str | None:
    """Create an admin when none exists; returns its username if one was created.

    Credentials: settings ``admin_username`` / ``admin_password`` (``RGAME_ADMIN_USERNAME``,
    ``RGAME_ADMIN_PASSWORD``; ``RGAME_ADMIN_USER`` also names the user). Without a password
    one is generated and printed once to stderr.
    """
    if db.scalar(select(User.id).where(User.role == Role.ADMIN).limit(1)) is not None:
        return None
    name = settings.admin_username or os.environ.get("RGAME_ADMIN_USER") or "admin"
    given = settings.admin_password.get_secret_value() if settings.admin_password else None
    password = given or generate_password()
    if db.scalar(select(User.id).where(User.username == name)) is not None:
        name = f"{name}-{secrets.token_hex(3)}"  # never promote an existing account
    db.add(
        User(
            username=name,
            kind=UserKind.REGISTERED,
            role=Role.ADMIN,
            password_hash=hash_password(password),
        )
    )
    try:
        db.commit()
    except IntegrityError:
        # Another process on the same database (a replica or shard starting at the same
        # moment: backend/cluster.py) made the admin first.
        db.rollback()
        if db.scalar(select(User.id).where(User.role == Role.ADMIN).limit(1)) is not None:
            return None
        raise
    if given is None:
        print(
            f"RGame: created admin {name!r} with password {password!r} (shown once; set "
            "RGAME_ADMIN_USER / RGAME_ADMIN_PASSWORD to choose)",
            file=sys.stderr,
            flush=True,
        )
    log.info("created admin account %r", name)
    return name
