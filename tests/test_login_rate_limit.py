"""Rate limits of login, registration and guest creation: token buckets per client
address and per account (``backend/api/rate_limits.py``), 429 with ``Retry-After`` and a
JSON ``detail``; a successful login is not blocked by another address's failures when it
comes from an address that logged in to the account before (the documented exemption)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_client import ADMIN, settings_for, sqlite_url
from starlette.types import ASGIApp, Receive, Scope, Send

from backend.api.rate_limits import AuthRateLimits, LoginAttempt, Refusal, TokenBuckets
from backend.core.config import RateLimit, Settings
from backend.main import create_app

__all__ = ["sqlite_url"]  # fixtures

PASSWORD = "rate-limit-pass"


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


# -- the buckets --------------------------------------------------------------------------
def test_bucket_burst_refill_and_retry_after():
    clock = FakeClock()
    b = TokenBuckets(burst=3, per_minute=6, clock=clock)  # one token per 10 s
    assert [b.take("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert b.take("a") == pytest.approx(10.0)
    assert b.take("b") == 0.0  # keys are independent
    clock.t += 4.0
    assert b.take("a") == pytest.approx(6.0)  # refused attempts take nothing
    clock.t += 6.0
    assert b.take("a") == 0.0 and b.take("a") == pytest.approx(10.0)
    b.give_back("a")
    assert b.take("a") == 0.0
    clock.t += 3600
    assert [b.take("a") for _ in range(4)][-1] > 0  # refilled to the burst, not beyond


def test_bucket_memory_is_bounded_and_full_buckets_keep_no_entry():
    clock = FakeClock()
    b = TokenBuckets(burst=2, per_minute=60, clock=clock, max_keys=100)
    for i in range(1000):
        b.take(i)
    assert len(b) == 100
    clock.t += 10
    b.take("x")
    b.give_back("x")
    assert "x" not in b._buckets  # full again: nothing kept
    with pytest.raises(ValueError):
        TokenBuckets(burst=0, per_minute=1)


def test_settings_validate_limits():
    s = Settings(rate_limit_guest_ip={"burst": 5, "per_minute": 2.5})  # type: ignore[arg-type]
    assert s.rate_limit_guest_ip == RateLimit(burst=5, per_minute=2.5)
    for bad in ({"burst": 0, "per_minute": 1}, {"burst": 1, "per_minute": 0}, {"burst": 1}):
        with pytest.raises(ValueError):
            Settings(rate_limit_login_ip=bad)  # type: ignore[arg-type]


def test_login_limits_count_failures_and_trust_known_addresses():
    clock = FakeClock()
    limits = AuthRateLimits(
        TokenBuckets(100, 60, clock),
        TokenBuckets(2, 1, clock),  # account: 2 failures, then one a minute
        TokenBuckets(1, 1, clock),
        TokenBuckets(1, 1, clock),
        trust_seconds=3600,
        clock=clock,
    )
    ok = limits.begin_login("home", "alice")
    assert isinstance(ok, LoginAttempt) and ok.account_token
    limits.login_succeeded(ok)  # home is now trusted for alice, and paid nothing
    for ip in ("x1", "x2"):
        assert isinstance(limits.begin_login(ip, "alice"), LoginAttempt)  # failures
    refused = limits.begin_login("x3", "alice")
    assert isinstance(refused, Refusal) and refused.retry_after == 60
    assert "account" in refused.message
    home = limits.begin_login("home", "alice")
    assert isinstance(home, LoginAttempt) and not home.account_token
    clock.t += 3601  # trust expires (and the account's bucket is full again)
    tries = [limits.begin_login("home", "alice") for _ in range(3)]
    assert [type(t) for t in tries] == [LoginAttempt, LoginAttempt, Refusal]


# -- through the API ----------------------------------------------------------------------
class ClientAddressFromHeader:
    """Test wrapper: the ASGI client address comes from ``x-test-ip`` (as a proxy-aware
    uvicorn would set it from ``X-Forwarded-For``)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] in ("http", "websocket"):
            for k, v in scope["headers"]:
                if k == b"x-test-ip":
                    scope = {**scope, "client": (v.decode(), 40000)}
        await self.app(scope, receive, send)


def _limited_client(url: str, **limits: Any) -> TestClient:
    loose = RateLimit(burst=1000, per_minute=1000)
    base = {
        "rate_limit_login_ip": loose,
        "rate_limit_login_account": loose,
        "rate_limit_register_ip": loose,
        "rate_limit_guest_ip": loose,
    }
    settings = settings_for(url, **{**base, **limits})
    return TestClient(ClientAddressFromHeader(create_app(settings)))


@pytest.fixture
def make_client(sqlite_url: str) -> Iterator[Any]:
    opened: list[TestClient] = []

    def make(**limits: Any) -> TestClient:
        c = _limited_client(sqlite_url, **limits)
        c.__enter__()
        opened.append(c)
        return c

    yield make
    for c in opened:
        c.__exit__(None, None, None)


def _login(c: TestClient, ip: str, user: str, password: str) -> Any:
    return c.post(
        "/api/auth/login", json={"username": user, "password": password}, headers={"x-test-ip": ip}
    )


def _register(c: TestClient, ip: str, user: str) -> Any:
    return c.post(
        "/api/auth/register",
        json={"username": user, "password": PASSWORD},
        headers={"x-test-ip": ip},
    )


def _assert_429(r: Any, words: str) -> int:
    assert r.status_code == 429, r.text
    seconds = int(r.headers["retry-after"])
    assert seconds >= 1
    assert words in r.json()["detail"] and f"retry in {seconds} s" in r.json()["detail"]
    return seconds


def test_failed_logins_per_address(make_client: Any):
    c = make_client(rate_limit_login_ip=RateLimit(burst=3, per_minute=1))
    assert _register(c, "10.0.0.9", "ip-victim").status_code == 201
    for _ in range(3):
        assert _login(c, "10.0.0.1", "ip-victim", "wrong-password").status_code == 401
    # one token a minute: at most 60 s (exact values are the fake-clock tests' business)
    assert _assert_429(_login(c, "10.0.0.1", "ip-victim", "wrong-password"), "this address") <= 60
    # the right password from the blocked address waits too (not checked at all) ...
    _assert_429(_login(c, "10.0.0.1", "ip-victim", PASSWORD), "this address")
    # ... but another address logs in, and so does a third with other names
    assert _login(c, "10.0.0.2", "ip-victim", PASSWORD).status_code == 200
    assert _login(c, "10.0.0.3", "nobody-here", "wrong-password").status_code == 401


def test_successful_logins_cost_nothing(make_client: Any):
    c = make_client(
        rate_limit_login_ip=RateLimit(burst=2, per_minute=1),
        rate_limit_login_account=RateLimit(burst=2, per_minute=1),
    )
    for _ in range(10):
        assert _login(c, "10.0.1.1", *ADMIN).status_code == 200


def test_account_limit_spares_the_owners_known_address(make_client: Any):
    c = make_client(rate_limit_login_account=RateLimit(burst=3, per_minute=1))
    assert _register(c, "10.0.2.1", "acct-victim").status_code == 201
    assert _login(c, "192.168.1.5", "acct-victim", PASSWORD).status_code == 200  # owner
    for i in range(3):  # a guesser spread over many addresses
        assert _login(c, f"10.9.0.{i}", "acct-victim", "wrong-password").status_code == 401
    _assert_429(_login(c, "10.9.0.99", "acct-victim", "wrong-password"), "this account")
    # documented: a new address waits even with the right password while the attack goes on
    _assert_429(_login(c, "172.16.0.1", "acct-victim", PASSWORD), "this account")
    # the owner's known address is not blocked by the others' failures
    assert _login(c, "192.168.1.5", "acct-victim", PASSWORD).status_code == 200
    # other accounts are not affected
    assert _login(c, "10.9.0.99", ADMIN[0], ADMIN[1]).status_code == 200


def test_unknown_names_are_limited_like_real_ones(make_client: Any):
    # same answers for a name that exists and one that does not: no existence oracle
    c = make_client(rate_limit_login_account=RateLimit(burst=2, per_minute=1))
    assert _register(c, "10.0.3.1", "real-name").status_code == 201
    for name in ("real-name", "ghost-name"):
        codes = [_login(c, f"10.3.{i}.1", name, "wrong-password").status_code for i in range(3)]
        assert codes == [401, 401, 429], name


def test_registration_and_guest_creation_per_address(make_client: Any):
    c = make_client(
        rate_limit_register_ip=RateLimit(burst=2, per_minute=2),
        rate_limit_guest_ip=RateLimit(burst=3, per_minute=6),
    )
    assert _register(c, "10.0.4.1", "reg-a").status_code == 201
    assert _register(c, "10.0.4.1", "reg-a").status_code == 409  # an attempt all the same
    assert _assert_429(_register(c, "10.0.4.1", "reg-c"), "registrations") <= 30
    assert _register(c, "10.0.4.2", "reg-c").status_code == 201
    guest = {"x-test-ip": "10.0.5.1"}
    assert [c.post("/api/auth/guest", headers=guest).status_code for _ in range(3)] == [201] * 3
    assert _assert_429(c.post("/api/auth/guest", headers=guest), "guest accounts") <= 10
    assert c.post("/api/auth/guest", headers={"x-test-ip": "10.0.5.2"}).status_code == 201


def test_guest_accounts_per_address_default_to_a_persons_rate(make_client: Any):
    # The default (Settings): 10 at once (tabs, cleared cookies), then 2 a minute, where a
    # script made 359 a minute before. One address's use does not touch another's.
    default = Settings.model_fields["rate_limit_guest_ip"].default
    assert default == RateLimit(burst=10, per_minute=2)
    c = make_client(rate_limit_guest_ip=default)
    me = {"x-test-ip": "10.0.7.1"}
    assert [c.post("/api/auth/guest", headers=me).status_code for _ in range(10)] == [201] * 10
    for _ in range(5):  # refused ones take nothing: the wait stays about half a minute
        assert 25 <= _assert_429(c.post("/api/auth/guest", headers=me), "guest accounts") <= 30
    assert c.post("/api/auth/guest", headers={"x-test-ip": "10.0.7.2"}).status_code == 201


def test_password_change_is_under_the_login_limits(make_client: Any):
    c = make_client(rate_limit_login_ip=RateLimit(burst=2, per_minute=1))
    r = _register(c, "10.0.6.1", "pw-limited")
    h = {"Authorization": f"Bearer {r.json()['access_token']}", "x-test-ip": "10.0.6.1"}
    wrong = {"current_password": "not-it-at-all", "new_password": "another-passphrase"}
    assert [c.post("/api/auth/password", json=wrong, headers=h).status_code for _ in range(2)] == [
        403,
        403,
    ]
    _assert_429(c.post("/api/auth/password", json=wrong, headers=h), "this address")


def test_the_429_is_in_the_openapi_schema(make_client: Any):
    paths = make_client().get("/openapi.json").json()["paths"]
    for path in ("/api/auth/guest", "/api/auth/register", "/api/auth/login", "/api/auth/password"):
        answer = paths[path]["post"]["responses"]["429"]
        assert "Retry-After" in answer["headers"]
