"""Schemathesis fuzzing of every REST operation against the app's own OpenAPI, in process
(``bench/rest_fuzzer.py``), derandomised: positive and negative examples as no one, a guest,
a user, the admin and a junk token, half with real path ids. No 5xx, and every declared
response conforms to its schema. ``python -m bench.fuzz`` runs the same for longer."""

from __future__ import annotations

from datetime import datetime

import pytest
from fastapi import HTTPException
from pydantic import BaseModel
from service_client import ADMIN, settings_for, sqlite_url

from backend.main import create_app
from bench.rest_fuzzer import FUZZ_SETTINGS, fuzz_rest

__all__ = ["sqlite_url"]  # fixture


@pytest.mark.slow
def test_fuzz_every_rest_operation(sqlite_url: str):
    app = create_app(settings_for(sqlite_url, **FUZZ_SETTINGS))
    report = fuzz_rest(app, admin=ADMIN, examples=2)
    assert report["errors_5xx"] == 0 and report["schema_violations"] == 0, report["first_failures"]
    ops = app.openapi()["paths"]
    n_ops = sum(len(v) for v in ops.values())
    assert report["operations"] == n_ops == len(report["per_operation"])
    assert all(n >= 10 for n in report["per_operation"].values()), report["per_operation"]
    # reached past authentication and into the handlers, not only refused at the door
    statuses = report["statuses"]
    assert statuses.get("200", 0) > 0 and statuses.get("401", 0) > 0
    assert statuses.get("422", 0) > 0 and statuses.get("404", 0) > 0


class _Stamp(BaseModel):
    at: datetime


def test_the_fuzzer_reports_server_errors_and_schema_violations(sqlite_url: str):
    """The checks are live: an operation that answers 500 for odd ids and a naive
    timestamp (what SQLite hands back, no RFC 3339 date-time) otherwise is reported."""
    app = create_app(settings_for(sqlite_url, **FUZZ_SETTINGS))

    @app.get("/api/fuzz-probe/{n}")
    def probe(n: int) -> _Stamp:
        if n % 2:
            raise HTTPException(500, "boom")
        return _Stamp(at=datetime(2026, 1, 1))

    app.router.routes.insert(0, app.router.routes.pop())  # before the frontend's mount at /
    report = fuzz_rest(app, admin=ADMIN, examples=10, fail_fast=False, only="/api/fuzz-probe")
    assert report["operations"] == 1
    assert report["errors_5xx"] > 0 and report["schema_violations"] > 0
    assert all("/api/fuzz-probe" in f for f in report["first_failures"])
