"""End to end: a real uvicorn server on 127.0.0.1 (free port, bounded lifetime) and the
headless bots driving 2–3 sessions over REST + websocket for a few seconds, on SQLite and
PostgreSQL. Afterwards every tick is in the database exactly once, its perception is the
one the bot was sent for that frame, its demonstrator action is the one the bot sent in
answer to the frame it names, and the lag is consistent."""

from __future__ import annotations

import asyncio
import json
import urllib.request
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest
from service_client import TEST_SECRET, migrate, pg_server
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.bots import BotConfig, run_bots
from backend.local_server import LocalServer, local_server
from backend.storage.models import PlaySession, SampleRecord, SessionState

__all__ = ["pg_server"]  # fixture

SERVER_LIFETIME_S = 120  # the server stops by itself even if the test is killed


def _database(backend: str, tmp: Path, request: pytest.FixtureRequest) -> str:
    if backend == "sqlite":
        return migrate(f"sqlite:///{tmp / 'e2e.db'}")
    return migrate(request.getfixturevalue("pg_server").create_database("rgame_e2e"))


def _serve(url: str, tmp: Path) -> AbstractContextManager[LocalServer]:
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": "admin",
        "RGAME_ADMIN_PASSWORD": "admin-password-1",
        "RGAME_LEARNER_KIND": "sogp",
    }
    return local_server(url, tmp / "server.log", env=env, lifetime_s=SERVER_LIFETIME_S)


CASES = [
    # backend, controller (platform), learner, sessions, noise, lag ms, dropout, and whether
    # the bots leave their sessions running (the server's shutdown must end and flush them)
    pytest.param("sqlite", "identity", "sogp", 3, 0.0, 0.0, 0.0, True, id="sqlite-virtual-sogp"),
    pytest.param("postgresql", "identity", "sogp", 3, 0, 0, 0, False, id="pg-virtual-sogp"),
    pytest.param("sqlite", "ugs", "sogp", 2, 0.05, 20.0, 0.1, False, id="sqlite-aibo-sogp-crowd"),
    pytest.param("postgresql", "ugs", "roger", 2, 0.0, 0.0, 0.0, True, id="pg-aibo-roger"),
]


@pytest.mark.parametrize(
    ("backend", "controller", "learner", "n", "noise", "lag", "drop", "keep"), CASES
)
def test_bots_drive_sessions_and_every_tick_is_stored_once(
    backend: str,
    controller: str,
    learner: str,
    n: int,
    noise: float,
    lag: float,
    drop: float,
    keep: bool,
    tmp_path: Path,
    request: pytest.FixtureRequest,
):
    url = _database(backend, tmp_path, request)
    # leaving the block stops the server: its shutdown must flush everything
    with _serve(url, tmp_path) as server:
        base = server.base
        cfg = BotConfig(
            url=base,
            controller=controller,
            seconds=3.0,
            noise=noise,
            lag_ms=lag,
            dropout=drop,
            learner=learner,
            seed=7,
            record=True,
            end_sessions=not keep,
        )
        summary = asyncio.run(run_bots(cfg, n))
        served = {r.session_id: _served_figures(base, r) for r in summary.results}

    assert summary.sessions == n and summary.errors == 0, summary.error_codes
    assert summary.ticks >= n * 30  # at least a second of frames per session
    assert summary.actions_acked >= summary.actions_sent - 2 * n  # in flight at the stop
    assert summary.lag_p50_ms is not None and summary.lag_p50_ms <= summary.lag_p99_ms
    if drop == 0:
        assert summary.actions_sent == summary.ticks

    engine = create_engine(url)
    try:
        with Session(engine) as db:
            for res in summary.results:
                sess = db.scalar(select(PlaySession).where(PlaySession.public_id == res.session_id))
                assert sess is not None and sess.state is SessionState.ENDED
                rows = db.scalars(
                    select(SampleRecord)
                    .where(SampleRecord.session_id == sess.id)
                    .order_by(SampleRecord.tick)
                ).all()
                lags = _check_session(rows, res, drop, lag)
                # the API's lag figures and exports agree with the log (on both backends)
                stored, csv_rows = served[res.session_id]
                if keep:  # still ticking when asked; shutdown stored the rest
                    assert 0 < stored["n"] <= lags.size and 0 < csv_rows <= len(rows)
                else:
                    assert stored["n"] == lags.size and stored["max"] == lags.max()
                    assert stored["p50"] == pytest.approx(float(np.percentile(lags, 50)))
                    assert csv_rows == len(rows)
    finally:
        engine.dispose()


def _served_figures(base: str, res) -> tuple[dict, int]:
    """The session's stored lag summary and the number of CSV rows, over REST."""

    def get(path: str) -> bytes:
        req = urllib.request.Request(base + path)
        req.add_header("Authorization", f"Bearer {res.token}")
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.read()

    lag = json.loads(get(f"/api/sessions/{res.session_id}/lag"))["stored"]
    csv_text = get(f"/api/sessions/{res.session_id}/samples.csv").decode()
    return lag, len(csv_text.strip().splitlines()) - 1


def _check_session(rows, res, drop: float, lag_ms: float) -> np.ndarray:
    ticks = np.array([r.tick for r in rows])
    # exactly once: contiguous from 0, no gaps, no duplicates
    assert ticks.size and np.array_equal(ticks, np.arange(ticks.size))
    # every frame the bot saw up to the last stored tick was ticked and stored
    assert max(res.perceptions) <= ticks.size
    seen = [f for f in res.perceptions if f < ticks.size]
    assert len(seen) >= 0.9 * min(ticks.size, max(res.perceptions))
    first_application: dict[int, int] = {}
    for r in rows:
        if r.tick in res.perceptions:  # perception t is what the bot was shown as frame t
            np.testing.assert_allclose(r.perception, res.perceptions[r.tick], rtol=1e-6, atol=1e-6)
        if r.frame_answered is None:
            assert r.demonstrator_action is None and r.source.value != "demonstrator"
            continue
        f = r.frame_answered
        assert f <= r.tick and f in res.actions  # answers a frame the bot was sent
        np.testing.assert_allclose(r.demonstrator_action, res.actions[f], rtol=1e-6, atol=1e-6)
        if r.source.value == "demonstrator":
            np.testing.assert_allclose(r.applied_action, r.demonstrator_action, atol=1e-6)
        first_application.setdefault(f, r.tick)
    lags = np.array([t - f for f, t in first_application.items()])
    assert lags.size >= 0.5 * ticks.size
    # a bot on loopback answers within the tick it was sent (well under 33 ms); under load
    # or with the configured delay a frame or two more.
    assert np.median(lags) <= (2 if lag_ms else 1)
    assert np.all(lags >= 0)
    answered = len(first_application)
    if drop == 0:  # no answer lost: nearly every frame's action was applied
        assert answered >= 0.8 * ticks.size
    return lags
