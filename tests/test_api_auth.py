"""Accounts: argon2 passwords, signed bearer tokens, guests, the bootstrap admin, and the
admin-only API (403 to demonstrators)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from service_client import (
    ADMIN,
    TEST_SECRET,
    admin_headers,
    client,
    guest,
    migrate,
    open_client,
    sqlite_url,
)
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from backend.core.security import (
    TokenError,
    create_token,
    decode_token,
    hash_password,
    verify_password,
)
from backend.storage.models import Role, User

__all__ = ["client", "sqlite_url"]  # fixtures


# -- security primitives ------------------------------------------------------------------
def test_password_hash_is_argon2id_and_verifies():
    h = hash_password("correct horse")
    assert h.startswith("$argon2id$") and "correct horse" not in h
    assert verify_password("correct horse", h)
    assert not verify_password("wrong horse", h)
    assert not verify_password("x", None) and not verify_password("x", "not-a-hash")
    with pytest.raises(ValueError):
        hash_password("")


def test_token_round_trip_expiry_and_tampering():
    t = create_token(42, "demonstrator", "guest", key="k1", ttl=60, now=1000.0)
    c = decode_token(t, key="k1", now=1030.0)
    assert (c.user_id, c.role, c.kind) == (42, "demonstrator", "guest")
    assert c.expires == pytest.approx(1060.0)
    with pytest.raises(TokenError, match="expired"):
        decode_token(t, key="k1", now=1060.0)
    with pytest.raises(TokenError, match="signature"):
        decode_token(t, key="other-key", now=1030.0)
    _, sig = t.split(".")
    forged = create_token(1, "admin", "registered", key="attacker", now=1000.0).split(".")[0]
    with pytest.raises(TokenError):
        decode_token(f"{forged}.{sig}", key="k1", now=1030.0)
    for junk in ("", "abc", "a.b.c", "." * 5):
        with pytest.raises(TokenError):
            decode_token(junk, key="k1")
    # two tokens for the same user differ (token id)
    t2 = create_token(42, "demonstrator", "guest", key="k1", ttl=60, now=1000.0)
    assert decode_token(t2, key="k1", now=1001.0).token_id != c.token_id


# -- routes -------------------------------------------------------------------------------
def test_guest_token_identifies_a_guest(client: TestClient):
    _, h = guest(client)
    me = client.get("/api/users/me", headers=h).json()
    assert me["kind"] == "guest" and me["role"] == "demonstrator"
    assert me["username"].startswith("guest-")
    _, h2 = guest(client)
    assert client.get("/api/users/me", headers=h2).json()["id"] != me["id"]


def test_register_login_and_bad_credentials(client: TestClient, sqlite_url: str):
    r = client.post("/api/auth/register", json={"username": "alice", "password": "s3cret-pw"})
    assert r.status_code == 201, r.text
    assert r.json()["user"]["kind"] == "registered"
    dup = client.post("/api/auth/register", json={"username": "alice", "password": "other-pw1"})
    assert dup.status_code == 409
    ok = client.post("/api/auth/login", json={"username": "alice", "password": "s3cret-pw"})
    assert ok.status_code == 200
    h = {"Authorization": f"Bearer {ok.json()['access_token']}"}
    assert client.get("/api/users/me", headers=h).json()["username"] == "alice"
    bad = client.post("/api/auth/login", json={"username": "alice", "password": "wrong-pw1"})
    assert bad.status_code == 401
    nobody = client.post("/api/auth/login", json={"username": "bob", "password": "whatever1"})
    assert nobody.status_code == 401
    short = client.post("/api/auth/register", json={"username": "carol", "password": "short"})
    assert short.status_code == 422
    reserved = client.post(
        "/api/auth/register", json={"username": "guest-x", "password": "long-enough"}
    )
    assert reserved.status_code == 422
    engine = create_engine(sqlite_url)
    with Session(engine) as db:
        stored = db.scalar(select(User.password_hash).where(User.username == "alice"))
    engine.dispose()
    assert stored is not None and stored.startswith("$argon2id$") and "s3cret" not in stored


def test_missing_bad_and_expired_tokens_are_401(client: TestClient):
    assert client.get("/api/users/me").status_code == 401
    bad = {"Authorization": "Bearer not-a-token"}
    assert client.get("/api/users/me", headers=bad).status_code == 401
    expired = create_token(1, "admin", "registered", key=TEST_SECRET, ttl=1, now=0.0)
    r = client.get("/api/users/me", headers={"Authorization": f"Bearer {expired}"})
    assert r.status_code == 401 and "expired" in r.json()["detail"]
    ghost = create_token(10**9, "admin", "registered", key=TEST_SECRET)
    assert (
        client.get("/api/users/me", headers={"Authorization": f"Bearer {ghost}"}).status_code == 401
    )


def test_admin_routes_are_admin_only(client: TestClient):
    _, h = guest(client)
    uid = client.get("/api/users/me", headers=h).json()["id"]
    admin_only = ("/api/admin/users", "/api/admin/sessions", "/api/admin/stats", "/api/users")
    for path in (*admin_only, f"/api/users/{uid}", f"/api/admin/users/{uid}/lag"):
        assert client.get(path, headers=h).status_code == 403, path
        assert client.get(path).status_code == 401, path
    ah = admin_headers(client)
    users = client.get("/api/admin/users", headers=ah)
    assert users.status_code == 200
    assert ADMIN[0] in {u["username"] for u in users.json()}
    assert client.get("/api/admin/sessions", headers=ah).status_code == 200
    assert client.get(f"/api/users/{uid}", headers=ah).json()["id"] == uid
    assert client.get("/api/users/999999", headers=ah).status_code == 404
    assert uid in {u["id"] for u in client.get("/api/users", headers=ah).json()}
    stats = client.get("/api/admin/stats", headers=ah).json()
    assert stats["users"] >= 2 and stats["live_sessions"] == 0


def test_a_role_claim_in_the_token_grants_nothing(client: TestClient):
    # The role comes from the database row, not the token: a demonstrator's token re-signed
    # with role=admin (possible only with the key) still maps to a demonstrator.
    _, h = guest(client)
    uid = client.get("/api/users/me", headers=h).json()["id"]
    tok = create_token(uid, "admin", "guest", key=TEST_SECRET)
    assert (
        client.get("/api/admin/users", headers={"Authorization": f"Bearer {tok}"}).status_code
        == 403
    )


def test_bootstrap_admin_created_once(sqlite_url: str, capsys: pytest.CaptureFixture[str]):
    engine = create_engine(sqlite_url)

    def admins() -> int:
        with Session(engine) as db:
            return db.scalar(select(func.count(User.id)).where(User.role == Role.ADMIN)) or 0

    c = open_client(sqlite_url)
    c.__exit__(None, None, None)
    c = open_client(sqlite_url, admin_username="someone-else", admin_password="pw-another-1")
    c.__exit__(None, None, None)
    assert admins() == 1
    engine.dispose()


def test_generated_admin_password_is_printed_and_works(
    tmp_path, capsys: pytest.CaptureFixture[str]
):
    url = migrate(f"sqlite:///{tmp_path / 'fresh.db'}")
    c = open_client(url, admin_username=None, admin_password=None)
    try:
        err = capsys.readouterr().err
        assert "created admin 'admin' with password" in err
        password = err.split("with password '")[1].split("'")[0]
        r = c.post("/api/auth/login", json={"username": "admin", "password": password})
        assert r.status_code == 200 and r.json()["user"]["role"] == "admin"
    finally:
        c.__exit__(None, None, None)
