"""Tokens and passwords: forged, expired and replayed tokens are refused; hashes are
argon2id with sane parameters and never the plaintext; a login for a name that does not
exist does the same argon2 work as one that does.

Replay here means a token used after its user logged out or changed the password (a
per-user ``token_version`` in the database, claim ``ver`` in the token): refused on REST and
on the websocket. The websocket takes the bearer token in ``hello``; there is no one-time
ticket to replay.
"""

from __future__ import annotations

import base64
import json
import re
import threading
import time
from typing import Any

import pytest
from argon2 import PasswordHasher
from fastapi.testclient import TestClient
from service_client import (
    ADMIN,
    TEST_SECRET,
    client,
    guest,
    hello,
    new_session,
    recv_until,
    sqlite_url,
)
from sqlalchemy import select, text

from backend.api import accounts
from backend.core import security
from backend.core.security import (
    TokenError,
    create_token,
    decode_token,
    dummy_hash,
    hash_password,
    verify_password,
)
from backend.storage.models import User

__all__ = ["client", "sqlite_url"]  # fixtures

KEY = "unit-test-key"
PASSWORD = "s3cret-passphrase"


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode()


def _payload(token: str) -> dict[str, Any]:
    p = token.split(".")[0]
    return json.loads(base64.urlsafe_b64decode(p + "=" * (-len(p) % 4)))


def _resign(claims: dict[str, Any] | str, key: str = KEY) -> str:
    """A token over any payload, correctly signed with ``key`` (only the key holder can)."""
    raw = claims if isinstance(claims, str) else json.dumps(claims)
    payload = _b64(raw.encode())
    return f"{payload}.{security._sign(payload, key)}"


# -- forged -------------------------------------------------------------------------------
def _forgeries() -> list[tuple[str, str]]:
    good = create_token(7, "demonstrator", "guest", key=KEY)
    payload, sig = good.split(".")
    claims = _payload(good)
    flipped = sig[:-1] + ("A" if sig[-1] != "A" else "B")
    as_admin = _b64(json.dumps({**claims, "sub": 1, "role": "admin"}).encode())
    none_header = _b64(b'{"alg":"none","typ":"JWT"}')
    hs256_header = _b64(b'{"alg":"HS256","typ":"JWT"}')
    return [
        ("bad signature", f"{payload}.{flipped}"),
        ("altered payload, old signature", f"{as_admin}.{sig}"),
        ("wrong key", create_token(7, "demonstrator", "guest", key="another-key")),
        ("empty signature (alg none)", f"{payload}."),
        ("JWT alg none", f"{none_header}.{payload}."),
        ("JWT HS256 header", f"{hs256_header}.{payload}.{sig}"),
        ("signature only", f".{sig}"),
        ("no dot", payload + sig),
        ("truncated signature", good[:-3]),
        ("truncated payload", good[5:]),
        ("half", good[: len(good) // 2]),
        ("empty", ""),
        ("non-ASCII signature", f"{payload}.{sig[:-1]}é"),
        ("non-ASCII payload", f"ü{payload}.{sig}"),
        ("too long", f"{payload}.{sig}" + "A" * 5000),
        ("whitespace", f" {good}"),
    ]


@pytest.mark.parametrize(("what", "token"), _forgeries(), ids=[w for w, _ in _forgeries()])
def test_forged_tokens_are_refused(what: str, token: str):
    with pytest.raises(TokenError):
        decode_token(token, key=KEY)


@pytest.mark.parametrize(
    "claims",
    [
        "not json",
        "[1, 2]",
        {"sub": True, "role": "admin", "kind": "guest", "exp": 2e9, "jti": "x"},
        {"sub": "1", "role": "admin", "kind": "guest", "exp": 2e9, "jti": "x"},
        {"sub": 1, "role": "admin", "kind": "guest", "exp": "2e9", "jti": "x"},
        {"sub": 1, "role": "admin", "kind": "guest", "jti": "x"},
        {"sub": 1, "role": "admin", "kind": "guest", "exp": 2e9, "jti": "x", "ver": "0"},
        {"sub": 1, "role": "admin", "kind": "guest", "exp": 2e9, "jti": "x", "ver": False},
        '{"sub": 1, "role": "a", "kind": "g", "exp": Infinity, "jti": "x"}',
        '{"sub": 1, "role": "a", "kind": "g", "exp": NaN, "jti": "x"}',
    ],
    ids=[
        "text",
        "list",
        "sub-bool",
        "sub-str",
        "exp-str",
        "no-exp",
        "ver-str",
        "ver-bool",
        "exp-inf",
        "exp-nan",
    ],
)
def test_signed_but_malformed_claims_are_refused(claims: Any):
    # Even with the key (a bug or a leak elsewhere), a badly typed claim is not read loosely.
    with pytest.raises(TokenError, match="malformed"):
        decode_token(_resign(claims), key=KEY)


def test_forged_tokens_get_401_on_rest_and_unauthorized_on_the_websocket(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    uid = client.get("/api/users/me", headers=h).json()["id"]
    payload, sig = tok.split(".")
    as_admin = _b64(json.dumps({**_payload(tok), "sub": 1}).encode())
    for bad in (
        f"{payload}.{sig[::-1]}",
        f"{as_admin}.{sig}",
        create_token(uid, "demonstrator", "guest", key="not-the-server-key"),
        tok[:-1],
    ):
        r = client.get("/api/users/me", headers={"Authorization": f"Bearer {bad}"})
        assert r.status_code == 401, bad
        assert r.headers["www-authenticate"] == "Bearer"
        with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(bad))
            err = recv_until(ws, lambda m: True, limit=1)
            assert err.code.value == "unauthorized" and err.fatal
    # a non-ASCII token in hello is refused, not a server fault
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok[:-1] + "é"))
        assert recv_until(ws, lambda m: True, limit=1).code.value == "unauthorized"
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["state"] == "created"


# -- expired ------------------------------------------------------------------------------
def test_expiry_follows_the_clock():
    tok = create_token(3, "demonstrator", "guest", key=KEY, ttl=60, now=1000.0)
    assert decode_token(tok, key=KEY, now=1059.9).user_id == 3
    for now in (1060.0, 1e12):
        with pytest.raises(TokenError, match="expired"):
            decode_token(tok, key=KEY, now=now)
    with pytest.raises(ValueError):
        create_token(3, "demonstrator", "guest", key=KEY, ttl=0)


def test_expired_token_is_refused_by_rest_and_websocket(client: TestClient):
    _, h = guest(client)
    sid = new_session(client, h)
    uid = client.get("/api/users/me", headers=h).json()["id"]
    old = create_token(uid, "demonstrator", "guest", key=TEST_SECRET, ttl=60, now=time.time() - 61)
    r = client.get("/api/users/me", headers={"Authorization": f"Bearer {old}"})
    assert r.status_code == 401 and "expired" in r.json()["detail"]
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(old))
        err = recv_until(ws, lambda m: True, limit=1)
        assert err.code.value == "unauthorized" and "expired" in err.message


# -- replayed (after logout / password change) --------------------------------------------
def _register(c: TestClient, name: str) -> tuple[str, dict[str, str]]:
    r = c.post("/api/auth/register", json={"username": name, "password": PASSWORD})
    assert r.status_code == 201, r.text
    tok = r.json()["access_token"]
    return tok, {"Authorization": f"Bearer {tok}"}


def _bearer(tok: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {tok}"}


def test_tokens_are_refused_after_logout_everywhere(client: TestClient):
    tok, h = _register(client, "logout-user")
    sid = new_session(client, h)
    r = client.post("/api/auth/login", json={"username": "logout-user", "password": PASSWORD})
    second = r.json()["access_token"]  # another device
    assert client.get("/api/users/me", headers=_bearer(second)).status_code == 200
    assert client.post("/api/auth/logout", headers=h).status_code == 204
    for old in (tok, second):
        r = client.get("/api/users/me", headers=_bearer(old))
        assert r.status_code == 401 and "revoked" in r.json()["detail"]
        assert client.post("/api/auth/logout", headers=_bearer(old)).status_code == 401
        with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(old))
            err = recv_until(ws, lambda m: True, limit=1)
            assert err.code.value == "unauthorized" and "revoked" in err.message
    # logging in again gives a token that works, and the session is still the user's
    r = client.post("/api/auth/login", json={"username": "logout-user", "password": PASSWORD})
    fresh = _bearer(r.json()["access_token"])
    assert client.get(f"/api/sessions/{sid}", headers=fresh).status_code == 200
    assert client.post("/api/auth/logout").status_code == 401


def test_guest_logout_revokes_the_guest_token(client: TestClient):
    _, h = guest(client)
    assert client.post("/api/auth/logout", headers=h).status_code == 204
    assert client.get("/api/users/me", headers=h).status_code == 401


def test_password_change_revokes_old_tokens_and_the_old_password(client: TestClient):
    _, h = _register(client, "pw-user")
    bad = {"current_password": "not-the-password", "new_password": "a-new-passphrase"}
    r = client.post("/api/auth/password", json=bad, headers=h)
    assert r.status_code == 403
    assert client.get("/api/users/me", headers=h).status_code == 200  # nothing changed
    body = {"current_password": PASSWORD, "new_password": "a-new-passphrase"}
    r = client.post("/api/auth/password", json=body, headers=h)
    assert r.status_code == 200, r.text
    new = _bearer(r.json()["access_token"])
    assert client.get("/api/users/me", headers=h).status_code == 401  # replayed old token
    assert client.get("/api/users/me", headers=new).status_code == 200
    login = {"username": "pw-user", "password": PASSWORD}
    assert client.post("/api/auth/login", json=login).status_code == 401
    login["password"] = "a-new-passphrase"
    assert client.post("/api/auth/login", json=login).status_code == 200
    short = {"current_password": "a-new-passphrase", "new_password": "short"}
    assert client.post("/api/auth/password", json=short, headers=new).status_code == 422
    _, gh = guest(client)
    assert client.post("/api/auth/password", json=body, headers=gh).status_code == 409


def test_tokens_without_a_version_claim_read_as_version_zero(client: TestClient):
    # Tokens issued before token versions existed carry no "ver": valid until the first bump.
    tok, h = _register(client, "legacy-user")
    claims = {k: v for k, v in _payload(tok).items() if k != "ver"}
    legacy = _resign(claims, key=TEST_SECRET)
    assert client.get("/api/users/me", headers=_bearer(legacy)).status_code == 200
    assert client.post("/api/auth/logout", headers=h).status_code == 204
    assert client.get("/api/users/me", headers=_bearer(legacy)).status_code == 401


# -- passwords ----------------------------------------------------------------------------
PHC = re.compile(r"^\$argon2id\$v=19\$m=(\d+),t=(\d+),p=(\d+)\$[A-Za-z0-9+/]+\$[A-Za-z0-9+/]+$")


def _params(phc: str) -> tuple[int, int, int]:
    m = PHC.match(phc)
    assert m is not None, phc
    return int(m[1]), int(m[2]), int(m[3])


def test_stored_hashes_are_argon2id_with_sane_parameters_never_plaintext(client: TestClient):
    _register(client, "hash-user")
    _, gh = guest(client)
    guest_name = client.get("/api/users/me", headers=gh).json()["username"]
    with client.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        rows = {u.username: u for u in db.scalars(select(User))}
        dump = json.dumps(
            [list(map(str, r)) for r in db.execute(text("SELECT * FROM users")).all()]
        )
    for name, password in (("hash-user", PASSWORD), (ADMIN[0], ADMIN[1])):
        phc = rows[name].password_hash
        assert phc is not None
        m_kib, t, p = _params(phc)
        # RFC 9106 low-memory profile; OWASP's floor is m = 19 MiB with t = 2
        assert m_kib >= 19 * 1024 and t >= 2 and p >= 1 and m_kib * t >= 2 * 19 * 1024
        assert password not in phc
        assert verify_password(password, phc) and not verify_password(password + "x", phc)
    assert PASSWORD not in dump and ADMIN[1] not in dump  # no column holds a plaintext
    assert rows[guest_name].password_hash is None
    assert len({rows["hash-user"].password_hash, hash_password(PASSWORD)}) == 2  # salted


def test_login_for_unknown_or_guest_names_verifies_a_dummy_hash(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
):
    """No timed assertion: each kind of failed login runs exactly one argon2 verification,
    against the user's hash or, for names without one, the dummy hash."""
    _register(client, "timing-user")
    _, gh = guest(client)
    guest_name = client.get("/api/users/me", headers=gh).json()["username"]
    calls: list[str | None] = []
    real = security.verify_password

    def spy(password: str, password_hash: str | None) -> bool:
        calls.append(password_hash)
        return real(password, password_hash)

    monkeypatch.setattr(security, "verify_password", spy)  # what verify_dummy calls
    monkeypatch.setattr(accounts, "verify_password", spy)  # what authenticate calls
    with client.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        user_hash = db.scalar(select(User.password_hash).where(User.username == "timing-user"))
    for name, expect in (
        ("no-such-user", dummy_hash()),
        (guest_name, dummy_hash()),
        ("timing-user", user_hash),
    ):
        calls.clear()
        r = client.post("/api/auth/login", json={"username": name, "password": "wrong-password"})
        assert r.status_code == 401 and r.json()["detail"] == "wrong username or password"
        assert calls == [expect], name
    _params(dummy_hash())  # the dummy is made with the same parameters as real hashes
    assert _params(dummy_hash()) == _params(user_hash or "")


def test_a_weaker_hash_is_upgraded_at_login(client: TestClient):
    _register(client, "rehash-user")
    weak = PasswordHasher(time_cost=1, memory_cost=8192, parallelism=1).hash(PASSWORD)
    maker = client.app.state.sessionmaker  # type: ignore[attr-defined]
    with maker() as db:
        db.scalars(select(User).where(User.username == "rehash-user")).one().password_hash = weak
        db.commit()
    r = client.post("/api/auth/login", json={"username": "rehash-user", "password": PASSWORD})
    assert r.status_code == 200
    with maker() as db:
        now = db.scalar(select(User.password_hash).where(User.username == "rehash-user"))
    assert now != weak and _params(now or "") == _params(hash_password("x"))


def test_at_most_a_few_hashes_run_at_once(monkeypatch: pytest.MonkeyPatch):
    # argon2 takes 64 MiB per hash: a burst of logins must not take it per request thread.
    # Each verification holds its slot until the test opens the gate, so the burst is seen
    # at its peak without guessing how long a hash takes.
    limit = security.MAX_CONCURRENT_HASHES
    active, peak, inside = [0], [0], threading.Condition()
    gate = threading.Event()

    class Gated:
        def verify(self, h: str, p: str) -> bool:
            with inside:
                active[0] += 1
                peak[0] = max(peak[0], active[0])
                inside.notify_all()
            gate.wait(30)
            with inside:
                active[0] -= 1
            return True

    monkeypatch.setattr(security, "_hasher", Gated())
    results: list[bool] = []
    threads = [
        threading.Thread(target=lambda: results.append(verify_password("p", "h")))
        for _ in range(12)
    ]
    for t in threads:
        t.start()
    try:
        with inside:
            assert inside.wait_for(lambda: active[0] == limit, timeout=30)
        # every slot is taken: the other threads wait for one outside the hasher
        assert not security._hash_slots.acquire(blocking=False)
    finally:
        gate.set()
    for t in threads:
        t.join(30)
    assert not any(t.is_alive() for t in threads) and results == [True] * 12
    assert peak[0] == limit
