"""Passwords and bearer tokens.

Passwords are hashed with argon2id (argon2-cffi's defaults, RFC 9106 low-memory profile:
m = 64 MiB, t = 3, p = 4); the PHC string goes into ``users.password_hash``. At most
:data:`MAX_CONCURRENT_HASHES` hashes or verifications run at once, so a burst of logins
cannot take 64 MiB per request thread. :func:`verify_dummy` spends the same work on a
login for a user that does not exist (or has no password), so the answer's timing does
not tell whether the name exists.

Tokens are signed, self-contained and short: ``<payload>.<signature>``, both base64url
without padding. The payload is compact JSON ``{"sub": user id, "role", "kind", "exp": Unix
seconds, "ver": the user's token version, "jti": random id}``; the signature is HMAC-SHA256
over the encoded payload with the settings' ``SECRET_KEY``. There is no algorithm field to
trick: one format, one algorithm. Verification is constant-time (:func:`hmac.compare_digest`
on bytes), checks the expiry and the claim types strictly; revocation (``ver`` against
``users.token_version``) is checked one layer up, in :mod:`backend.api.accounts`. Guest
tokens are ordinary tokens of a guest user (``kind`` ``guest``), so a guest who keeps the
token can reconnect to their sessions.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import json
import math
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Any

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

DEFAULT_TOKEN_TTL = 7 * 24 * 3600  # one week: a crowd demonstrator comes back the next day
MAX_TOKEN_LENGTH = 4096
MAX_CONCURRENT_HASHES = 4  # x 64 MiB of argon2 memory at most
_hasher = PasswordHasher()
_hash_slots = threading.BoundedSemaphore(MAX_CONCURRENT_HASHES)
_dummy_hash: str | None = None
_dummy_lock = threading.Lock()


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
    version: int = 0


def hash_password(password: str) -> str:
    """The argon2id PHC string of ``password``."""
    if not password:
        raise ValueError("password must not be empty")
    with _hash_slots:
        return _hasher.hash(password)


def verify_password(password: str, password_hash: str | None) -> bool:
    """True if ``password`` matches the stored hash (False for a missing or corrupt hash)."""
    if not password_hash:
        return False
    try:
        with _hash_slots:
            return _hasher.verify(password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def needs_rehash(password_hash: str) -> bool:
    """True if ``password_hash`` was made with other parameters than the current ones."""
    try:
        return _hasher.check_needs_rehash(password_hash)
    except (InvalidHashError, ValueError):
        return True


def dummy_hash() -> str:
    """A hash of a random password with the current parameters (made once, on first use)."""
    global _dummy_hash
    with _dummy_lock:
        if _dummy_hash is None:
            _dummy_hash = hash_password(secrets.token_urlsafe(16))
        return _dummy_hash


def verify_dummy(password: str) -> bool:
    """Do the work of a real verification against :func:`dummy_hash`; always False."""
    verify_password(password, dummy_hash())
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
    version: int = 0,
) -> str:
    """A signed bearer token for ``user_id``, valid ``ttl`` seconds from ``now``.

    ``version`` is the user's token version at issue (``users.token_version``); bumping the
    column revokes every token issued before.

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
        "ver": int(version),
        "jti": secrets.token_hex(8),
    }
    payload = _b64(json.dumps(claims, separators=(",", ":")).encode())
    return f"{payload}.{_sign(payload, key)}"


def _typed(claims: dict[str, Any], name: str, kind: type | tuple[type, ...]) -> Any:
    value = claims[name]
    # bool is an int in Python; a claim of true must not read as user 1
    if isinstance(value, bool) or not isinstance(value, kind):
        raise TypeError(f"claim {name!r} has the wrong type")
    return value


def decode_token(token: str, key: str, now: float | None = None) -> TokenClaims:
    """Verify ``token`` and return its claims.

    Raises
    ------
    TokenError
        Malformed (including non-ASCII text and wrongly typed claims), bad signature or
        expired.
    """
    if (
        not isinstance(token, str)
        or len(token) > MAX_TOKEN_LENGTH
        or not token.isascii()
        or token.count(".") != 1
    ):
        raise TokenError("malformed token")
    payload, sig = token.split(".")
    if not hmac.compare_digest(sig.encode(), _sign(payload, key).encode()):
        raise TokenError("bad token signature")
    try:
        claims: Any = json.loads(_unb64(payload))
        if not isinstance(claims, dict):
            raise TypeError("claims are not an object")
        out = TokenClaims(
            user_id=_typed(claims, "sub", int),
            role=_typed(claims, "role", str),
            kind=_typed(claims, "kind", str),
            expires=float(_typed(claims, "exp", (int, float))),
            token_id=_typed(claims, "jti", str),
            # tokens issued before versions existed carry none: version 0, the column default
            version=_typed(claims, "ver", int) if "ver" in claims else 0,
        )
    except (ValueError, KeyError, TypeError, binascii.Error) as exc:
        raise TokenError("malformed token payload") from exc
    if not math.isfinite(out.expires):
        raise TokenError("malformed token payload")
    if (time.time() if now is None else now) >= out.expires:
        raise TokenError("token expired")
    return out


def generate_password(n_bytes: int = 12) -> str:
    """A random URL-safe password (for the bootstrap admin)."""
    return secrets.token_urlsafe(n_bytes)
