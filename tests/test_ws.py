"""The session websocket through TestClient: join, frames, actions and acks; ownership;
every kind of bad input gets its error while the session keeps ticking; floods; reconnect
within the grace period resumes the same session; grace expiry pauses it."""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator

import numpy as np
import pytest
import waits
from fastapi.testclient import TestClient
from service_client import (
    guest,
    hello,
    is_error,
    is_type,
    new_session,
    open_client,
    recv_until,
    sqlite_url,
)
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session
from starlette.websockets import WebSocketDisconnect

from backend.protocol import Frame
from backend.storage.models import Episode, PlaySession, SampleRecord

__all__ = ["sqlite_url"]  # fixture


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    c = open_client(sqlite_url, max_messages_per_second=40.0, reconnect_grace_seconds=0.6)
    yield c
    c.__exit__(None, None, None)


def _frames(ws, n: int) -> list[Frame]:
    return [recv_until(ws, is_type("frame")) for _ in range(n)]


def _witness_ticks(client: TestClient, n: int) -> None:
    """Until a session of another user, ticking on the same clock, has run ``n`` ticks:
    what a session that is not stopped would have run meanwhile, without guessing a time."""
    _, h = guest(client)
    sid = new_session(client, h, platform="aibo", task="ugs", demonstrator="hcc")
    assert client.post(f"/api/sessions/{sid}/resume", headers=h).json()["state"] == "running"
    waits.client_ticks(client, sid, n)
    client.post(f"/api/sessions/{sid}/end", headers=h)


def test_join_frames_actions_and_acks(client: TestClient, sqlite_url: str):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok, client="test"))
        welcome = recv_until(ws, lambda m: True, limit=1)
        assert welcome.type == "welcome" and welcome.frame == 0
        assert welcome.session.session_id == sid and welcome.session.platform == "virtual"
        assert [d.name for d in welcome.spaces.actuation] == ["y"]
        assert welcome.session.tick_hz == 30
        sent: dict[int, float] = {}
        seen: dict[int, float] = {}
        for _ in range(20):
            f = recv_until(ws, is_type("frame"))
            seen[f.frame] = f.perception[0]
            sent[f.frame] = -0.5 * f.perception[0]
            ws.send_text(
                json.dumps(
                    {"type": "action", "frame": f.frame, "action": [sent[f.frame]], "seq": f.frame}
                )
            )
            ack = recv_until(ws, is_type("ack"))
            assert ack.seq == f.frame and ack.frame == f.frame and ack.tick >= f.frame
        frames = sorted(seen)
        assert frames == list(range(frames[0], frames[0] + len(frames)))  # one per tick
        ws.send_text(json.dumps({"type": "ping", "t": 12.5, "seq": 999}))
        pong = recv_until(ws, is_type("pong"))
        assert pong.t == 12.5 and pong.seq == 999
    r = client.post(f"/api/sessions/{sid}/end", headers=h)
    assert r.json()["state"] == "ended"
    engine = create_engine(sqlite_url)
    with Session(engine) as db:
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == sid))
        rows = db.scalars(
            select(SampleRecord)
            .where(SampleRecord.session_id == sess.id)
            .order_by(SampleRecord.tick)
        ).all()
    engine.dispose()
    ticks = [r.tick for r in rows]
    assert ticks == list(range(len(ticks))) and len(ticks) >= max(seen)
    for r in rows:
        if r.tick in seen:  # the perception logged for tick t is the one sent as frame t
            assert r.perception[0] == pytest.approx(seen[r.tick], abs=1e-6)
        if r.frame_answered is not None:  # paired with the action that answered it
            assert r.demonstrator_action[0] == pytest.approx(sent[r.frame_answered], abs=1e-6)
            assert r.tick >= r.frame_answered
    answered = [r for r in rows if r.tick in sent and r.source.value == "demonstrator"]
    assert len(answered) >= 15
    lag = client.get(f"/api/sessions/{sid}/lag", headers=h).json()["stored"]
    assert lag["n"] >= 15 and 0 <= lag["p50"] <= lag["p99"]


def test_cannot_join_another_users_session(client: TestClient):
    tok_a, h_a = guest(client)
    tok_b, _ = guest(client)
    sid = new_session(client, h_a)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok_b))
        err = recv_until(ws, lambda m: True, limit=1)
        assert err.type == "error" and err.code.value == "session_not_found" and err.fatal
        with pytest.raises(WebSocketDisconnect):
            ws.receive_text()
    # a query token of one user and a hello token of another is refused too
    with client.websocket_connect(f"/ws/sessions/{sid}?token={tok_a}") as ws:
        ws.send_text(hello(tok_b))
        assert recv_until(ws, lambda m: True, limit=1).code.value == "unauthorized"
    # the session was never started by these attempts
    assert client.get(f"/api/sessions/{sid}", headers=h_a).json()["state"] == "created"


@pytest.mark.parametrize(
    ("first", "code"),
    [
        (None, "unauthorized"),  # bad token in hello
        ("query", "unauthorized"),  # bad token in the query string
        ("missing", "session_not_found"),
        ("mismatch", "forbidden"),  # hello names another session than the URL
    ],
)
def test_join_refusals(client: TestClient, first: str | None, code: str):
    tok, h = guest(client)
    sid = new_session(client, h)
    if first == "query":
        url, msg = f"/ws/sessions/{sid}?token=forged.token", hello(tok)
    elif first == "missing":
        url, msg = "/ws/sessions/0123456789abcdef", hello(tok)
    elif first == "mismatch":
        url, msg = f"/ws/sessions/{sid}", hello(tok, session_id=new_session(client, h))
    else:
        url, msg = f"/ws/sessions/{sid}", hello("forged.token")
    with client.websocket_connect(url) as ws:
        if first != "query":
            ws.send_text(msg)
        err = recv_until(ws, lambda m: True, limit=1)
        assert err.type == "error" and err.code.value == code and err.fatal


def test_messages_before_hello_and_wrong_version(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(json.dumps({"type": "action", "frame": 0, "action": [0.0], "seq": 3}))
        err = recv_until(ws, lambda m: True, limit=1)
        assert err.code.value == "not_joined" and err.seq == 3 and not err.fatal
        ws.send_text(json.dumps({"type": "hello", "version": 99, "token": tok}))
        assert recv_until(ws, lambda m: True, limit=1).code.value == "unsupported_version"
        ws.send_text(hello(tok))
        assert recv_until(ws, lambda m: True, limit=1).type == "welcome"


BAD_INPUTS = [  # (raw text, error code, seq the error names)
    ("{not json", "malformed", None),
    ("[1, 2, 3]", "malformed", None),
    (json.dumps({"type": "teleport", "seq": 1}), "unknown_type", 1),
    (
        json.dumps({"type": "action", "frame": 0, "action": [0.1, 0.2], "seq": 2}),
        "wrong_dimension",
        2,
    ),
    ('{"type": "action", "frame": 0, "action": [NaN], "seq": 3}', "invalid_number", 3),
    ('{"type": "action", "frame": 0, "action": [1e999], "seq": 4}', "invalid_number", 4),
    (json.dumps({"type": "action", "frame": 0, "action": [7.0], "seq": 5}), "out_of_range", 5),
    (json.dumps({"type": "action", "frame": 10**9, "action": [0.0], "seq": 6}), "bad_frame", 6),
    (json.dumps({"type": "action", "frame": 0, "action": [0.0], "extra": 1}), "malformed", None),
    (json.dumps({"type": "action", "frame": -1, "action": [0.0]}), "malformed", None),
    (json.dumps({"type": "episode_start", "start": 3, "seq": 7}), "malformed", 7),  # virtual
    (json.dumps({"type": "hello", "version": 1, "token": "x"}), "malformed", None),  # joined
    (json.dumps({"type": "ping", "t": 0, "pad": "x" * 20000}), "too_large", None),
]


def test_bad_input_gets_errors_and_the_session_goes_on(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        before = recv_until(ws, is_type("frame")).frame
        for raw, code, seq in BAD_INPUTS:
            ws.send_text(raw)
            err = recv_until(ws, is_type("error"))
            assert (err.code.value, err.seq, err.fatal) == (code, seq, False), raw[:60]
        ws.send_bytes(b"\xff\xfe binary junk")
        assert recv_until(ws, is_type("error")).code.value == "malformed"
        # still ticking, and a valid action is still taken in
        f = recv_until(ws, lambda m: m.type == "frame" and m.frame > before + 3)
        ws.send_text(json.dumps({"type": "action", "frame": f.frame, "action": [0.25], "seq": 100}))
        assert recv_until(ws, is_type("ack")).seq == 100
        g = recv_until(ws, lambda m: m.type == "frame" and m.frame > f.frame + 1)
        assert g.source.value == "demonstrator"
    state = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert state["state"] == "running" and state["live"]["error"] is None


def test_flood_is_rate_limited_then_disconnected_but_the_session_survives(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        ping = json.dumps({"type": "ping", "t": 1.0})
        for _ in range(80):  # 2x the 40/s limit within a moment
            ws.send_text(ping)
        err = recv_until(ws, is_error("rate_limited"))
        assert not err.fatal
        recv_until(ws, is_type("frame"))  # connection still open, frames still coming
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        for _ in range(400):  # far beyond 4x the limit: fatal
            ws.send_text(ping)
        fatal = recv_until(ws, lambda m: m.type == "error" and m.fatal, limit=2000)
        assert fatal.code.value == "rate_limited"
    t0 = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["tick"]
    waits.client_ticks(client, sid, 6)  # it ticks on
    after = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert after["state"] == "running" and after["live"]["tick"] > t0


def test_reconnect_within_grace_resumes_the_same_session(sqlite_url: str):
    client = open_client(sqlite_url, reconnect_grace_seconds=5.0)
    try:
        _reconnect_within_grace(client)
    finally:
        client.__exit__(None, None, None)


def _reconnect_within_grace(client: TestClient) -> None:
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        for _ in range(10):
            f = recv_until(ws, is_type("frame"))
            ws.send_text(json.dumps({"type": "action", "frame": f.frame, "action": [0.3]}))
        last = recv_until(ws, lambda m: m.type == "frame" and m.source.value == "demonstrator")
        last = last.frame
    waits.client_ticks(client, sid, 9)  # inside the 5 s grace: learner or default in control
    live = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert live["state"] == "running" and live["live"]["clients"] == 0
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        welcome = recv_until(ws, is_type("welcome"))
        assert welcome.session.session_id == sid and welcome.frame > last
        f = recv_until(ws, is_type("frame"))
        assert f.frame >= welcome.frame
        # released on disconnect: nobody demonstrated meanwhile
        assert f.source.value != "demonstrator"
    status = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]
    assert status["learner_updates"] >= 5


def test_grace_expiry_pauses_and_a_join_resumes(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("frame"))
    waits.until_sync(
        lambda: client.get(f"/api/sessions/{sid}", headers=h).json()["state"] == "paused",
        10,
        "paused after the grace period",
    )
    tick = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["tick"]
    _witness_ticks(client, 6)  # while another session ticks, the paused one does not
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["tick"] == tick
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        assert recv_until(ws, is_type("welcome")).frame == tick
        f = recv_until(ws, lambda m: m.type == "frame" and m.frame > tick + 2)
        assert f.frame > tick
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["state"] == "running"


def test_pause_resume_and_end_over_rest(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("frame"))
        assert client.post(f"/api/sessions/{sid}/pause", headers=h).json()["state"] == "paused"
        t = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["tick"]
        _witness_ticks(client, 5)  # while another session ticks, the paused one does not
        assert client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["tick"] == t
        assert client.post(f"/api/sessions/{sid}/resume", headers=h).json()["state"] == "running"
        recv_until(ws, lambda m: m.type == "frame" and m.frame > t + 1)
        assert client.post(f"/api/sessions/{sid}/end", headers=h).json()["state"] == "ended"
        err = recv_until(ws, is_error("session_ended"))
        assert err.fatal
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        assert recv_until(ws, lambda m: True, limit=1).code.value == "session_ended"
    assert client.post(f"/api/sessions/{sid}/pause", headers=h).status_code == 409


def test_episodes_are_logged_with_their_ticks(client: TestClient, sqlite_url: str):
    tok, h = guest(client)
    sid = new_session(client, h, platform="aibo", task="ugs")
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        _frames(ws, 5)
        ws.send_text(json.dumps({"type": "episode_end", "success": True, "seq": 1}))
        recv_until(ws, is_type("ack"))
        f = recv_until(ws, lambda m: m.type == "frame" and m.episode == 1)
        ws.send_text(json.dumps({"type": "episode_start", "start": 2, "seed": 5, "seq": 2}))
        recv_until(ws, is_type("ack"))
        g = recv_until(ws, lambda m: m.type == "frame" and m.episode == 2)
        assert len(g.perception) == 24 and g.frame > f.frame
        _frames(ws, 3)
    client.post(f"/api/sessions/{sid}/end", headers=h)
    engine = create_engine(sqlite_url)
    with Session(engine) as db:
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == sid))
        eps = db.scalars(
            select(Episode).where(Episode.session_id == sess.id).order_by(Episode.number)
        ).all()
        rows = db.execute(
            select(SampleRecord.tick, SampleRecord.episode_id)
            .where(SampleRecord.session_id == sess.id)
            .order_by(SampleRecord.tick)
        ).all()
    engine.dispose()
    assert [e.number for e in eps] == [0, 1, 2]
    assert eps[0].success is True and eps[2].start == {"seed": 5, "start": 2, "start_location": 2}
    assert all(e.end_tick is not None for e in eps)
    for a, b in itertools.pairwise(eps):
        assert b.start_tick == a.end_tick + 1
    by_ep = {e.id: e for e in eps}
    for tick, ep_id in rows:  # every tick belongs to the episode whose range holds it
        e = by_ep[ep_id]
        assert e.start_tick <= tick <= e.end_tick
    assert np.unique([t for t, _ in rows]).size == len(rows)


def test_a_client_that_never_says_hello_is_disconnected(client: TestClient):
    _, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        for _ in range(25):
            ws.send_text(json.dumps({"type": "ping", "t": 0.0}))
        codes = []
        while not codes or not codes[-1][1]:
            m = recv_until(ws, is_type("error"))
            codes.append((m.code.value, m.fatal))
        assert codes[-1] == ("not_joined", True) and len(codes) == 21
        with pytest.raises(WebSocketDisconnect):
            ws.receive_text()
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["state"] == "created"


def test_human_gated_controller_is_switched_by_the_client(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h, platform="aibo", task="ugs", demonstrator="hgc")
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        assert recv_until(ws, is_type("welcome")).session.demonstrator == "hgc"
        f = recv_until(ws, is_type("frame"))
        assert f.source.value != "demonstrator"  # off until switched on
        ws.send_text(json.dumps({"type": "action", "frame": f.frame, "hgc": True, "seq": 1}))
        on = recv_until(ws, is_type("ack")).tick
        g = recv_until(ws, lambda m: m.type == "frame" and m.frame > on + 1)
        assert g.source.value == "demonstrator"
        ws.send_text(json.dumps({"type": "action", "frame": g.frame, "hgc": False, "seq": 2}))
        off = recv_until(ws, is_type("ack")).tick
        k = recv_until(ws, lambda m: m.type == "frame" and m.frame > off + 1)
        assert k.source.value != "demonstrator"
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["learner_updates"] > 0


def test_with_the_helper_off_the_players_own_action_demonstrates(client: TestClient):
    # An hgc session is a human session with the HCC at hand: a player who never switches
    # it on teaches by playing (a study condition that offers the helper must be playable).
    tok, h = guest(client)
    sid = new_session(client, h, platform="aibo", task="ugs", demonstrator="hgc")
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        welcome = recv_until(ws, is_type("welcome"))
        mid = [(d.low + d.high) / 2 for d in welcome.spaces.actuation]
        f = recv_until(ws, is_type("frame"))
        assert f.source.value != "demonstrator"  # nobody demonstrates yet
        msg = {"type": "action", "frame": f.frame, "action": mid, "mode": "hold", "seq": 1}
        ws.send_text(json.dumps(msg))
        held = recv_until(ws, is_type("ack")).tick
        g = recv_until(ws, lambda m: m.type == "frame" and m.frame > held + 1)
        assert g.source.value == "demonstrator"  # the player's held action, helper off
    live = client.get(f"/api/sessions/{sid}", headers=h).json()["live"]
    assert live["learner_updates"] > 0


def test_a_hand_coded_demonstrator_session_runs_without_a_client(client: TestClient):
    _, h = guest(client)
    sid = new_session(client, h, platform="aibo", task="ugs", demonstrator="hcc")
    assert client.post(f"/api/sessions/{sid}/resume", headers=h).json()["state"] == "running"
    waits.client_tick_until(client, sid, lambda live: live.loop.updates >= 5)
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["live"]["learner_updates"] >= 5


def test_outbox_drops_old_frames_and_gives_up_on_a_client_that_does_not_read():
    import asyncio

    from backend.api.ws import MAX_QUEUED_CONTROL, MAX_QUEUED_FRAMES, Outbox
    from backend.protocol import Pong, parse_server_message

    async def main() -> None:
        out = Outbox()
        for i in range(MAX_QUEUED_FRAMES + 5):
            out.push_frame(f"frame-{i}")
        assert out.frames_dropped == 5
        out.send(Pong(t=1.0, server_time=2.0))
        assert parse_server_message(await out.get()).type == "pong"  # replies go first
        assert await out.get() == "frame-5"  # the oldest frames were dropped
        for _ in range(MAX_QUEUED_CONTROL + 1):
            out.send(Pong(t=1.0, server_time=2.0))
        texts = []
        while (t := await out.get()) is not None:
            texts.append(t)
        last = parse_server_message(texts[-1])
        assert last.type == "error" and last.fatal and last.code.value == "rate_limited"
        assert len(texts) == MAX_QUEUED_CONTROL + 1

    asyncio.run(main())
