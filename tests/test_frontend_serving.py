"""The app serves the built frontend at / with a fallback to index.html for client-side
routes, while API, docs and websocket paths keep their own answers."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from service_client import settings_for, sqlite_url

import backend.main as main

__all__ = ["sqlite_url"]  # fixture


@pytest.fixture
def dist(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "dist"
    (d / "assets").mkdir(parents=True)
    (d / "index.html").write_text("<!doctype html><title>RGame</title><main id=app></main>")
    (d / "participate.html").write_text("<!doctype html><title>RGame study</title><main id=study>")
    (d / "assets" / "app.js").write_text("console.log('rgame')")
    monkeypatch.setattr(main, "FRONTEND_DIST", d)
    return d


def test_static_frontend_with_spa_fallback(dist: Path, sqlite_url: str):
    with TestClient(main.create_app(settings_for(sqlite_url))) as c:
        r = c.get("/")
        assert r.status_code == 200 and "id=app" in r.text
        js = c.get("/assets/app.js")
        assert js.status_code == 200 and "rgame" in js.text
        assert "javascript" in js.headers["content-type"]
        fallback = c.get("/play/some-session")
        assert fallback.status_code == 200 and "id=app" in fallback.text
        # a crowd study's link is the participant's page
        study = c.get("/s/some-study?PROLIFIC_PID=x")
        assert study.status_code == 200 and "id=study" in study.text
        assert c.get("/api/health").json()["status"] == "ok"
        assert c.get("/api/no-such-route").status_code == 404
        assert c.get("/docs").status_code == 200
        assert c.get("/openapi.json").json()["info"]["title"] == "RGame"


def test_no_frontend_mounted_without_a_build(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sqlite_url: str
):
    monkeypatch.setattr(main, "FRONTEND_DIST", tmp_path / "missing")
    with TestClient(main.create_app(settings_for(sqlite_url))) as c:
        assert c.get("/").status_code == 404
        assert c.get("/api/health").status_code == 200
