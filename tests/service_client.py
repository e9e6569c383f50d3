"""Helpers for the API and websocket tests: an app on a migrated database, guest accounts,
and reading server messages until one matches."""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from alembic import command
from alembic.config import Config
from db_servers import PostgresServer, running_postgres
from fastapi.routing import iter_route_contexts
from fastapi.testclient import TestClient
from sqlalchemy.orm import sessionmaker
from starlette.routing import Mount, Route, WebSocketRoute

from backend.api.accounts import ensure_admin
from backend.core.config import Settings
from backend.core.db import make_engine
from backend.main import create_app
from backend.protocol import parse_server_message

TEST_SECRET = "test-secret-key-0123456789abcdef"
ADMIN = ("admin", "admin-password-1")
REPO = Path(__file__).resolve().parents[1]


def migrate(url: str) -> str:
    """Upgrade the database at ``url`` to head (``alembic.command.upgrade``)."""
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")
    return url


# Fixtures: test modules import them by name (a tests/conftest.py would capture
# pytest-alembic's built-in tests, which test_storage.py runs itself).
@pytest.fixture(scope="session")
def pg_server() -> Iterator[PostgresServer]:
    with running_postgres() as server:
        yield server


def sqlite_template(directory: Path) -> Path:
    """A SQLite file in ``directory`` at the head revision with the test admin
    (:data:`ADMIN`) in it; the ``sqlite_template`` fixture (``conftest.py``) makes it once
    per test run and the modules' databases are copies of it, so each module pays neither
    the migration nor the admin's argon2 hash at its first app start."""
    path = directory / "rgame.db"
    url = migrate(f"sqlite:///{path}")
    engine = make_engine(url)
    try:
        with sessionmaker(engine)() as db:
            assert ensure_admin(db, settings_for(url)) == ADMIN[0]
    finally:
        engine.dispose()
    return path


def copy_sqlite(src: Path, dst: Path) -> str:
    """``dst`` as a copy of the SQLite database ``src`` (SQLite's online backup, so pages
    still in a write-ahead log come along); its URL."""
    with (
        contextlib.closing(sqlite3.connect(src)) as a,
        contextlib.closing(sqlite3.connect(dst)) as b,
    ):
        a.backup(b)
    return f"sqlite:///{dst}"


@pytest.fixture(scope="module")
def sqlite_url(tmp_path_factory: pytest.TempPathFactory, sqlite_template: Path) -> str:
    """A migrated SQLite file shared by a module's tests (each test makes its own users),
    with the admin of :data:`ADMIN` already in it."""
    return copy_sqlite(sqlite_template, tmp_path_factory.mktemp("db") / "rgame.db")


NO_ADMISSION_LIMITS: dict[str, Any] = {
    "sessions_per_guest": None,
    "sessions_per_registered": None,
    "session_capacity": {},
}


def settings_for(url: str, **overrides: Any) -> Settings:
    base: dict[str, Any] = {
        "database_url": url,
        "secret_key": TEST_SECRET,
        "admin_username": ADMIN[0],
        "admin_password": ADMIN[1],
        "learner_kind": "sogp",
        # Admission control is tested with explicit limits (test_admission.py); the other
        # tests make several sessions per guest and per app, so the limits are lifted here.
        **NO_ADMISSION_LIMITS,
        # The freeze is for a server process: in the test process, whose heap holds every
        # test module and library, its two full collections cost 0.3-0.7 s per app start
        # (a third of the fast lane). test_gc_freeze.py and test_heap_trim.py turn it on,
        # and the server-lane tests run the service with its defaults.
        "gc_freeze": False,
    }
    return Settings(**{**base, **overrides})


def open_client(url: str, **overrides: Any) -> TestClient:
    """A started TestClient (lifespan run); the caller must ``__exit__`` it."""
    c = TestClient(create_app(settings_for(url, **overrides)))
    c.__enter__()
    return c


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    """A started app on the module's SQLite database, closed after the test."""
    c = open_client(sqlite_url)
    yield c
    c.__exit__(None, None, None)


def guest(c: TestClient) -> tuple[str, dict[str, str]]:
    r = c.post("/api/auth/guest")
    assert r.status_code == 201, r.text
    tok = r.json()["access_token"]
    return tok, {"Authorization": f"Bearer {tok}"}


def admin_headers(c: TestClient) -> dict[str, str]:
    r = c.post("/api/auth/login", json={"username": ADMIN[0], "password": ADMIN[1]})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


def new_session(c: TestClient, headers: dict[str, str], **body: Any) -> str:
    spec = {"platform": "virtual", "learner_kind": "sogp", "seed": 1, **body}
    r = c.post("/api/sessions", json=spec, headers=headers)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def hello(token: str, **extra: Any) -> str:
    return json.dumps({"type": "hello", "version": 1, "token": token, **extra})


def recv_until(ws: Any, pred: Callable[[Any], bool], limit: int = 300) -> Any:
    """Read server messages until ``pred(msg)``; fail after ``limit`` messages."""
    for _ in range(limit):
        msg = parse_server_message(ws.receive_text())
        if pred(msg):
            return msg
    raise AssertionError(f"no matching message within {limit} messages")


def is_type(kind: str) -> Callable[[Any], bool]:
    return lambda m: m.type == kind


def is_error(code: str) -> Callable[[Any], bool]:
    return lambda m: m.type == "error" and m.code.value == code


def app_routes(client: TestClient) -> set[tuple[str, str]]:
    """Every route the app serves, as ``(method, path)``; ``WS`` for websockets."""
    out: set[tuple[str, str]] = set()
    # iter_route_contexts flattens included routers (their paths with prefixes)
    for ctx in iter_route_contexts(client.app.routes):  # type: ignore[attr-defined]
        route = ctx.original_route
        if isinstance(route, WebSocketRoute):
            out.add(("WS", ctx.path))
        elif isinstance(route, Mount):
            out.add(("MOUNT", ctx.path))
        elif isinstance(route, Route):
            out |= {(m, ctx.path) for m in (ctx.methods or ()) if m != "HEAD"}
        else:
            out.add((type(route).__name__, str(ctx.path)))
    return out
