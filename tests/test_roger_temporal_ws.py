"""The temporal ROGER in a live session through the websocket: a guest picks it, teaches
it for a few dozen frames, lets go, and the learner (in its own worker process, as ROGER's
sessions run) drives with a confidence of its own."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from service_client import guest, hello, is_type, new_session, open_client, recv_until, sqlite_url

__all__ = ["sqlite_url"]  # fixture


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    c = open_client(sqlite_url)
    yield c
    c.__exit__(None, None, None)


def test_a_live_session_learns_and_predicts_with_the_temporal_learner(client: TestClient):
    assert "roger_temporal" in client.get("/api/learners").json()
    tok, h = guest(client)
    sid = new_session(client, h, learner_kind="roger_temporal")
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok, client="test"))
        assert recv_until(ws, lambda m: True, limit=1).type == "welcome"
        taught = 0
        while taught < 60:  # teach y = -0.5 x, one action per frame
            f = recv_until(ws, is_type("frame"))
            act = {"type": "action", "frame": f.frame, "action": [-0.5 * f.perception[0]]}
            ws.send_text(json.dumps({**act, "seq": f.frame}))
            recv_until(ws, is_type("ack"))
            taught += 1
        ws.send_text(json.dumps({"type": "action", "frame": f.frame, "action": None, "seq": 0}))
        learner_frames = []
        for _ in range(200):  # hands off: the learner answers
            f = recv_until(ws, is_type("frame"))
            if f.source.value == "learner":
                learner_frames.append(f)
            if len(learner_frames) >= 20:
                break
        assert len(learner_frames) >= 20
        assert max(f.learner_confidence for f in learner_frames) > 0.5
    info = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert info["learner_kind"] == "roger_temporal"
    assert info["live"]["learner_updates"] >= 30
    assert client.post(f"/api/sessions/{sid}/end", headers=h).json()["state"] == "ended"


def test_a_live_session_consolidates_in_the_background_while_it_plays(sqlite_url: str):
    """Its worker consolidates after every 40 taught pairs (the server's setting) in a job
    process of its own; the session ticks on meanwhile and serves the result."""
    c = open_client(sqlite_url, consolidate_every_pairs=40, max_consolidations=1)
    try:
        tok, h = guest(c)
        params = {"window": 2000, "consolidation": {"gate_power": 0.3, "transition_beta": 1.0}}
        sid = new_session(c, h, learner_kind="roger_temporal", learner_params=params)
        with c.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
            ws.send_text(hello(tok, client="test"))
            assert recv_until(ws, lambda m: True, limit=1).type == "welcome"
            for _ in range(60):  # two maps in runs of 10 frames: what consolidation splits
                f = recv_until(ws, is_type("frame"))
                side = 0.5 if (f.frame // 10) % 2 else -0.5
                act = [side - 0.3 * f.perception[0]]
                ws.send_text(
                    json.dumps({"type": "action", "frame": f.frame, "action": act, "seq": f.frame})
                )
                recv_until(ws, is_type("ack"))
            ws.send_text(json.dumps({"type": "action", "frame": f.frame, "action": None, "seq": 0}))
            done, frames = None, 0
            while frames < 30 * 60:  # a minute of frames at most, until the job is in
                recv_until(ws, is_type("frame"))
                frames += 1
                if frames % 15 == 0:
                    info = c.get(f"/api/sessions/{sid}/learner", headers=h).json()
                    if info["consolidation"]["done"] >= 1:
                        done = info
                        break
            assert done is not None, "no consolidation finished"
            assert done["consolidation"]["failed"] == 0
            assert done["consolidation"]["last"]["experts_before"] >= 1
            assert done["points_seen"] >= 40
            for _ in range(10):  # it goes on playing from the consolidated learner
                recv_until(ws, is_type("frame"))
        live = c.get(f"/api/sessions/{sid}", headers=h).json()["live"]
        assert live["learner_updates"] >= 40 and live["state"] == "running"
    finally:
        c.__exit__(None, None, None)
