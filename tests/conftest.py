"""Test lanes: every test is marked by what it needs, so a lane can leave the costly ones out.

Markers (declared in ``pyproject.toml``) are given here from what a test uses, so no test
file has to remember them:

``browser``
    drives a real Chromium through Playwright (its module imports ``playwright``);
``postgres``
    talks to the throw-away PostgreSQL server (the ``pg_server`` fixture, a
    ``postgres`` parameter of a backend-parametrised fixture, or ``running_postgres()``
    in a module that has no SQLite variant of the test);
``server``
    starts the service (or nginx, or a bench's server) as a separate process on loopback;
``slow``
    longer statistical or soak runs (set by hand with ``@pytest.mark.slow``), and the
    modules of :data:`_SLOW_MODULES` and tests of :data:`_SLOW_TESTS`.

``make test`` runs everything; ``make test-fast`` runs
``-m "not browser and not postgres and not server and not slow"``: the unit and in-process
tests, in two pytest-xdist workers, in under 90 s on the 2-core machine.

What keeps the in-process tests cheap (the fixtures below and ``service_client.py``): each
module's SQLite database is a copy of one migrated template that already holds the test
admin; the apps start without the server's gc freeze; an app's start-up OpenAPI schema is
built once per route set (``openapi_memo.py``); passwords outside the hashing tests are
hashed with a low argon2 work factor.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from argon2 import PasswordHasher

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:  # the support modules (db_servers, service_client) import flat
    sys.path.insert(0, str(TESTS))

# Substrings of a test module's source that mean its tests start a process serving on
# loopback (the service through backend.local_server, a bench's server, nginx, uvicorn).
_SERVER_MARKS = (
    "local_server(",
    "LocalServer(",
    "nginx_proxy(",
    "serve(",
    "sigkill_run(",
    "FaultClient(",
    '"uvicorn"',
    '"backend.cluster"',
)

# Whole modules out of the fast lane, and why (they run in ``make test``).
_SLOW_MODULES = {
    # LeRobot's loader in its own interpreter (torch, torchvision): ``make test`` makes
    # .venv-lerobot first, ``make test-fast`` does not.
    "test_study_lerobot_load.py": "needs make lerobot-venv",
}

# Single tests out of the fast lane, and why: each waits seconds on real time or runs a whole
# bench, and the lane keeps faster tests of the same code. They run in ``make test``.
_SLOW_TESTS = {
    # 140 frames played at the service's 30 Hz over the websocket, then a statistical
    # estimate (5 s); test_reliability.py and test_crowd_*.py test the estimate itself.
    "test_crowd_api.py::test_the_random_demonstrator_gets_the_lowest_data_reliability",
    # 100 ticks at 30 Hz with a learner worker process (4 s); the sogp case stays in the
    # lane, and test_learner_process.py and test_tick.py test the worker process.
    "test_trial_clock.py::test_learner_history_grows[roger]",
    # whole bench runs (2-3 s each); the benches' own functions stay in the lane
    "test_bench_crowd.py::test_the_export_bench_reports_rows_and_memory",
    "test_bench_growth.py::test_main_prints_one_json_summary_last",
}

_sources: dict[Path, str] = {}


# Modules about the password hashing itself, which keep argon2-cffi's default parameters.
_REAL_ARGON2 = ("test_security_tokens.py", "test_api_auth.py")
# What the other tests hash with: argon2id all the same, at about a millisecond instead of
# the defaults' 64 MiB x 3 passes (0.1-0.2 s of both cores per hash; 150 of them made a
# quarter of the fast lane). A test's own logins and registrations work as served;
# only the work factor is lower, as Django's test settings lower theirs.
_CHEAP_HASHER = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)


@pytest.fixture(autouse=True)
def _cheap_argon2(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Outside :data:`_REAL_ARGON2`, a test's password hashes are made and checked with
    :data:`_CHEAP_HASHER` (and so is its dummy hash, reset for the test). Module and
    session fixtures (the template database's admin) set up before this one, with the
    defaults; a login upgrades such a hash to the current parameters, as in production."""
    if Path(str(request.node.fspath)).name in _REAL_ARGON2:
        return
    from backend.core import security

    monkeypatch.setattr(security, "_hasher", _CHEAP_HASHER)
    monkeypatch.setattr(security, "_dummy_hash", None)


@pytest.fixture(scope="session", autouse=True)
def _openapi_once_per_route_set() -> Iterator[None]:
    """Each in-process app's start-up schema from a memo (``openapi_memo.py``)."""
    from openapi_memo import memoised

    with memoised():
        yield


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The migrated SQLite file with the test admin that ``service_client.sqlite_url``
    copies for each module (made once per run)."""
    from service_client import sqlite_template as make

    return make(tmp_path_factory.mktemp("db-template"))


def _source(item: pytest.Item) -> str:
    path = Path(str(item.fspath))
    if path not in _sources:
        try:
            _sources[path] = path.read_text(encoding="utf-8")
        except OSError:
            _sources[path] = ""
    return _sources[path]


def _string_params(item: pytest.Item) -> set[str]:
    callspec = getattr(item, "callspec", None)
    if callspec is None:
        return set()
    return {p for p in callspec.params.values() if isinstance(p, str)}


def _uses_postgres(item: pytest.Item, source: str) -> bool:
    params = _string_params(item)
    if "postgres" in params:
        return True
    if "sqlite" in params:
        return False
    if "pg_server" in getattr(item, "fixturenames", ()):
        return True
    return "running_postgres(" in source or 'getfixturevalue("pg_server")' in source


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        source = _source(item)
        if "playwright" in source:
            item.add_marker(pytest.mark.browser)
        if _uses_postgres(item, source):
            item.add_marker(pytest.mark.postgres)
        if any(mark in source for mark in _SERVER_MARKS):
            item.add_marker(pytest.mark.server)
        name = Path(str(item.fspath)).name
        if name in _SLOW_MODULES or f"{name}::{item.name}" in _SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
