"""Passwords and bearer tokens.

Passwords are hashed with argon2id (argon2-cffi's defaults, RFC 9106 low-memory profile);
the PHC string goes into ``users.password_hash``.

Tokens are signed, self-contained and short: ``<payload>.<signature>``, both base64url
without padding. The payload is compact JSON ``{"sub": user id, "role", "kind", "exp": Unix
seconds, "jti": random id}``; the signature is HMAC-SHA256 over the encoded payload with the
settings' ``SECRET_KEY``. Verification is constant-time (:func:`hmac.compare_digest`) and
checks the expiry. Guest tokens are ordinary tokens of a guest user (``kind`` ``guest``),
so a guest who keeps the token can reconnect to their sessions.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import json
import secrets
import time
from dataclasses import dataclass
from typing import Any

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

DEFAULT_TOKEN_TTL = 7 * 24 * 3600  # one week: a crowd demonstrator comes back the next day
_hasher = PasswordHasher()


class TokenError(ValueError):
    """A token that is malformed, not signed with our key, or expired."""


@dataclass(frozen=True, slots=True)
class TokenClaims:
    """What a verified token says."""

    user_id: int
    role: str
    kind: str
    expires: float
    token_id: str


def hash_password(password: str) -> str:
    """The argon2id PHC string of ``password``."""
    if not password:
        raise ValueError("password must not be empty")
    return _hasher.hash(password)


def verify_password(password: str, password_hash: str | None) -> bool:
    """True if ``password`` matches the stored hash (False for a missing or corrupt hash)."""
    if not password_hash:
        return False
    try:
        return _hasher.verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _sign(payload: str, key: str) -> str:
    return _b64(hmac.new(key.encode(), payload.encode(), hashlib.sha256).digest())


def create_token(
    user_id: int,
    role: str,
    kind: str,
    key: str,
    ttl: float = DEFAULT_TOKEN_TTL,
    now: float | None = None,
) -> str:
    """A signed bearer token for ``user_id``, valid ``ttl`` seconds from ``now``.

    Examples
    --------
    >>> t = create_token(7, "demonstrator", "guest", key="k")
    >>> decode_token(t, key="k").user_id
    7
    """
    if ttl <= 0:
        raise ValueError("ttl must be positive")
    issued = time.time() if now is None else now
    claims = {
        "sub": int(user_id),
        "role": role,
        "kind": kind,
        "exp": round(issued + ttl, 3),
        "jti": secrets.token_hex(8),
    }
    payload = _b64(json.dumps(claims, separators=(",", ":")).encode())
    return f"{payload}.{_sign(payload, key)}"


def decode_token(token: str, key: str, now: float | None = None) -> TokenClaims:
    """Verify ``token`` and return its claims.

    Raises
    ------
    TokenError
        Malformed, bad signature or expired.
    """
    if not isinstance(token, str) or token.count(".") != 1 or len(token) > 4096:
        raise TokenError("malformed token")
    payload, sig = token.split(".")
    if not hmac.compare_digest(sig, _sign(payload, key)):
        raise TokenError("bad token signature")
    try:
        claims: Any = json.loads(_unb64(payload))
        out = TokenClaims(
            user_id=int(claims["sub"]),
            role=str(claims["role"]),
            kind=str(claims["kind"]),
            expires=float(claims["exp"]),
            token_id=str(claims["jti"]),
        )
    except (ValueError, KeyError, TypeError, binascii.Error) as exc:
        raise TokenError("malformed token payload") from exc
    if (time.time() if now is None else now) >= out.expires:
        raise TokenError("token expired")
    return out


def generate_password(n_bytes: int = 12) -> str:
    """A random URL-safe password (for the bootstrap admin)."""
    return secrets.token_urlsafe(n_bytes)
