"""The server's trial clock and learner history, through TestClient: frames carry
``time_left``; when it runs out the episode ends with a ``time_up`` event and the game's
verdict and the next one starts; the session keeps a growing learner history a second."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from service_client import (
    admin_headers,
    guest,
    hello,
    is_type,
    new_session,
    open_client,
    recv_until,
    sqlite_url,
)
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.protocol import Frame
from backend.storage.models import Episode, PlaySession

__all__ = ["sqlite_url"]  # fixture


@pytest.fixture(scope="module")
def client(sqlite_url: str) -> Iterator[TestClient]:
    c = open_client(sqlite_url)
    yield c
    c.__exit__(None, None, None)


def _until_time_up(ws) -> tuple[list[Frame], Frame]:
    """Frames of the current trial, then the one carrying the ``time_up`` event."""
    frames: list[Frame] = []
    while True:
        f = recv_until(ws, is_type("frame"))
        if "time_up" in f.events:
            return frames, f
        frames.append(f)
        assert len(frames) < 200, "the trial never timed out"


def _episodes(url: str, sid: str) -> list[Episode]:
    with Session(create_engine(url)) as db:
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == sid))
        assert sess is not None
        return list(
            db.scalars(
                select(Episode).where(Episode.session_id == sess.id).order_by(Episode.number)
            )
        )


def test_trial_times_out_as_failure_and_the_next_starts(client: TestClient, sqlite_url: str):
    tok, h = guest(client)
    sid = new_session(client, h, trial_seconds=1)
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok))
        before, up = _until_time_up(ws)
        lefts = [f.time_left for f in before if f.episode == 0]
        assert lefts[0] is not None and lefts[0] <= 1.0
        assert all(b < a for a, b in itertools.pairwise(lefts))  # counts down
        assert up.episode == 0 and up.time_left == 0.0
        after = recv_until(ws, is_type("frame"))
        assert after.episode == 1 and after.time_left == pytest.approx(1.0)
        # and the second trial runs out too
        _, up2 = _until_time_up(ws)
        assert up2.episode == 1
        assert recv_until(ws, is_type("frame")).episode == 2
    client.post(f"/api/sessions/{sid}/end", headers=h)
    eps = _episodes(sqlite_url, sid)
    assert [e.number for e in eps] == [0, 1, 2]
    assert [e.success for e in eps[:2]] == [False, False]  # a scorer out of time failed
    assert eps[0].end_tick - eps[0].start_tick + 1 == 30  # 1 s of 30 Hz ticks
    assert eps[1].start_tick == eps[0].end_tick + 1


def test_goalie_out_of_time_succeeds_unless_it_conceded(client: TestClient, sqlite_url: str):
    tok, h = guest(client)
    sid = new_session(
        client, h, platform="aibo", task="goalie", demonstrator="none", trial_seconds=1
    )
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok))
        _, up = _until_time_up(ws)
        recv_until(ws, is_type("frame"))  # the next episode has started
    client.post(f"/api/sessions/{sid}/end", headers=h)
    first = _episodes(sqlite_url, sid)[0]
    assert first.success is (up.score == 0)


def test_trial_seconds_bounds(client: TestClient):
    _, h = guest(client)
    for bad in (0, 0.5, 3601, "long"):
        body = {"platform": "virtual", "learner_kind": "sogp", "trial_seconds": bad}
        r = client.post("/api/sessions", json=body, headers=h)
        assert r.status_code == 422, (bad, r.text)
    assert client.get("/api/sessions", headers=h).json() == []  # nothing was created
    sid = new_session(client, h)
    live = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]
    assert live["trial_seconds"] == 150.0  # the thesis' 2.5-minute trials


@pytest.mark.parametrize("kind", ["sogp", "roger"])  # roger: a learner in its own process
def test_learner_history_grows(client: TestClient, kind: str):
    tok, h = guest(client)
    sid = new_session(client, h, demonstrator="none", learn_from_default=True, learner_kind=kind)
    url = f"/api/sessions/{sid}/learner/history"
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, lambda m: m.type == "frame" and m.frame >= 40)
        first = client.get(url, headers=h).json()
        recv_until(ws, lambda m: m.type == "frame" and m.frame >= 100)
        second = client.get(url, headers=admin_headers(client)).json()  # admins see it too
    assert first["kind"] == kind and first["every_seconds"] == 1.0
    a, b = first["entries"], second["entries"]
    assert len(a) >= 1 and len(b) > len(a)
    assert b[: len(a)] == a  # appended to, oldest first
    ticks = [e["tick"] for e in b]
    assert all(t2 - t1 == 30 for t1, t2 in itertools.pairwise(ticks))  # once a second
    points = [e["points_seen"] for e in b]
    assert points == sorted(points) and points[-1] > points[0]  # learning from the default
    assert all(e["experts"] is not None and e["memory_bytes"] > 0 for e in b[1:])
    assert b[-1]["experts"] >= 1
    _, other = guest(client)
    assert client.get(url, headers=other).status_code == 404
    client.post(f"/api/sessions/{sid}/end", headers=h)
    assert client.get(url, headers=h).status_code == 409
