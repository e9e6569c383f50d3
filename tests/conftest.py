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
    longer statistical or soak runs (set by hand with ``@pytest.mark.slow``).

``make test`` runs everything; ``make test-fast`` runs
``-m "not browser and not postgres and not server and not slow"``: the unit and in-process
tests, in about a minute on the 2-core machine.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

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
)

_sources: dict[Path, str] = {}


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
