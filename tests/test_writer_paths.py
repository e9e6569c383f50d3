"""The sample writer's write paths (SQLite executemany, PostgreSQL COPY, SQLAlchemy Core)
store the same rows; row encoding edge cases; the live session's timing status; Ack.frame."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from service_client import guest, hello, is_type, migrate, new_session, open_client, pg_server
from service_client import recv_until as recv
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.protocol import Ack, parse_server_message
from backend.storage import writer as writer_module
from backend.storage.models import PlaySession, SampleRecord
from backend.storage.writer import COLUMNS, SampleWriter, encode_row

__all__ = ["pg_server"]  # fixture


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def engine(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('w') / 'w.db'}"
    else:
        url = request.getfixturevalue("pg_server").create_database("rgame_writer")
    eng = make_engine(migrate(url))
    yield eng
    eng.dispose()


def _session(engine: Engine) -> int:
    with Session(engine) as db:
        s = PlaySession(platform="aibo", learner_kind="sogp")
        db.add(s)
        db.commit()
        return s.id


def _samples(n: int, seed: int) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(n):
        demo = t % 3 != 0
        out.append(
            Sample(
                tick=t,
                episode=0,
                nominal_time=t / 30,
                wall_time=1.7e9 + t / 30,
                perception=rng.uniform(-2, 1, 24),
                demonstrator_action=rng.uniform(-1, 1, 10) if demo else None,
                demonstrator_frame=t - 1 if demo else None,
                learner_action=rng.uniform(-1, 1, 10),
                learner_confidence=float(rng.random()),
                source=Source.DEMONSTRATOR if demo else Source.LEARNER,
                confidence=float(rng.random()),
                intervention=bool(t % 5 == 0),
                demonstration_requested=bool(t % 7 == 0),
                applied_action=rng.uniform(-1, 1, 10),
                learned=demo,
                sim_version="aibo-1",
                sim_state={"tick": t, "ball": [0.5, np.float64(0.25)]} if t % 4 == 0 else None,
                info={"events": ["kick"] if t % 6 == 0 else [], "score": np.int64(t // 10)},
            )
        )
    return out


def _stored(engine: Engine, sid: int) -> list[tuple]:
    cols = [getattr(SampleRecord, c) for c in COLUMNS if c != "session_id"]
    with Session(engine) as db:
        rows = db.execute(
            select(SampleRecord.id, *cols)
            .where(SampleRecord.session_id == sid)
            .order_by(SampleRecord.tick)
        ).all()
    ids = [r[0] for r in rows]
    assert ids == sorted(ids)  # inserted in tick order
    return [tuple(v.tobytes() if isinstance(v, np.ndarray) else v for v in r[1:]) for r in rows]


def test_fast_path_and_core_path_store_identical_rows(engine: Engine):
    samples = _samples(300, seed=1)
    fast, core = SampleWriter(engine, batch_size=64), SampleWriter(engine, method="core")
    assert fast.method == ("sqlite" if engine.dialect.name == "sqlite" else "copy")
    sid_fast, sid_core = _session(engine), _session(engine)
    for s in samples:
        if fast.add(s, session_id=sid_fast):
            fast.flush()
        core.add(s, session_id=sid_core)
    fast.close()
    core.close()
    a, b = _stored(engine, sid_fast), _stored(engine, sid_core)
    assert len(a) == 300 and a == b
    ticks = [r[COLUMNS.index("tick") - 1] for r in a]
    assert ticks == list(range(300))
    # a retry of rows already stored adds nothing (ON CONFLICT DO NOTHING on both paths)
    again = SampleWriter(engine)
    for s in samples[100:150]:
        again.add(s, session_id=sid_fast)
    assert again.flush() == 50
    assert _stored(engine, sid_fast) == a


def test_mixed_vector_lengths_and_many_blocks_store_identical_rows(
    engine: Engine, monkeypatch: pytest.MonkeyPatch
):
    # Sessions of different platforms share the writer: rows of other vector lengths
    # interleave within one buffer block, and a flush spans several blocks.
    monkeypatch.setattr(writer_module, "_BLOCK_ROWS", 64)
    wide = _samples(200, seed=3)
    narrow = [
        dataclasses.replace(
            s,
            perception=s.perception[:6],
            learner_action=s.learner_action[:2],
            applied_action=s.applied_action[:2],
            demonstrator_action=None
            if s.demonstrator_action is None
            else s.demonstrator_action[:2],
        )
        for s in _samples(200, seed=4)
    ]
    fast, core = SampleWriter(engine, batch_size=10_000), SampleWriter(engine, method="core")
    sids = {w: (_session(engine), _session(engine)) for w in (fast, core)}
    for a, b in zip(wide, narrow, strict=True):
        for w in (fast, core):
            w.add(a, session_id=sids[w][0])
            w.add(b, session_id=sids[w][1])
    assert fast.pending == 400 and len(fast._blocks) == 7
    fast.close()
    core.close()
    for k in (0, 1):
        stored = _stored(engine, sids[fast][k])
        assert len(stored) == 200 and stored == _stored(engine, sids[core][k])
    narrow_row = _stored(engine, sids[fast][1])[1]
    assert len(narrow_row[COLUMNS.index("perception") - 1]) == 6 * 4


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_encode_row_edge_cases():
    s = _samples(1, seed=2)[0]
    row = dict(zip(COLUMNS, encode_row(s, 7), strict=True))
    assert row["session_id"] == 7 and row["tick"] == 0
    np.testing.assert_array_equal(
        np.frombuffer(row["perception"], "<f4"), s.perception.astype(np.float32)
    )
    assert json.loads(row["sim_state"]) == {"tick": 0, "ball": [0.5, 0.25]}
    assert json.loads(row["info"]) == {"events": ["kick"], "score": 0}

    s.learner_action[2] = np.nan  # a broken learner's output is logged as zeros there
    # (the arrays are mutable, the dataclass is not)
    again = dict(zip(COLUMNS, encode_row(s, 7), strict=True))
    learner = np.frombuffer(again["learner_action"], "<f4")
    assert learner[2] == 0.0 and np.isfinite(learner).all()

    s.perception[0] = 1e39  # finite in float64, inf in float32: refused, not stored as inf
    with pytest.raises(ValueError, match="NaN or inf"):
        encode_row(s, 7)
    with pytest.raises(ValueError, match="1-D"):
        encode_row(dataclasses.replace(s, perception=np.zeros((2, 12))), 7)


def test_bad_method_is_refused(tmp_path: Path):
    eng = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        with pytest.raises(ValueError, match="PostgreSQL"):
            SampleWriter(eng, method="copy")
        with pytest.raises(ValueError, match="one of"):
            SampleWriter(eng, method="fast")
    finally:
        eng.dispose()


def test_ack_frame_is_optional():
    old = parse_server_message('{"type": "ack", "seq": 3, "tick": 40}')
    assert isinstance(old, Ack) and old.frame is None
    new = parse_server_message(Ack(seq=3, tick=40, frame=38).model_dump_json())
    assert isinstance(new, Ack) and new.frame == 38


@pytest.fixture
def client(tmp_path: Path) -> Iterator:
    c = open_client(migrate(f"sqlite:///{tmp_path / 'svc.db'}"))
    yield c
    c.__exit__(None, None, None)


def test_live_status_reports_tick_lateness_and_round_trip(client):
    token, headers = guest(client)
    sid = new_session(client, headers)
    with client.websocket_connect(f"/ws/sessions/{sid}?token={token}") as ws:
        ws.send_text(hello(token))
        recv(ws, is_type("welcome"))
        for seq in range(1, 61):
            f = recv(ws, is_type("frame"))
            ws.send_text(
                json.dumps({"type": "action", "frame": f.frame, "action": [0.1], "seq": seq})
            )
        live = client.get(f"/api/sessions/{sid}", headers=headers).json()["live"]
    late, rtt = live["tick_lateness_ms"], live["frame_rtt_ms"]
    assert 0 < late["n"] <= 90 and late["budget"] == 5.0
    assert 0 <= late["over_budget"] <= late["n"]
    assert late["p50"] <= late["p99"] <= late["max"]
    assert 0 < rtt["n"] <= 60 and 0 < rtt["p50"] <= rtt["max"]
    assert rtt["budget"] == 5.0 and 0 <= rtt["over_budget"] <= rtt["n"]
    # the virtual platform + SOGP is tiny work: the session moved onto the event loop
    assert live["inline"] is True and 0 < live["work_ms"] < 1.5


def test_registry_spreads_session_phases_over_the_period(client):
    _, headers = guest(client)
    ids = [new_session(client, headers, seed=i) for i in range(5)]
    registry = client.app.state.registry
    sessions = [registry.get(i) for i in ids]
    phases = [s.phase for s in sessions]
    assert phases == [0.0, 0.5, 0.25, 0.75, 0.125]  # each new one in the largest gap
    live = sessions[3]
    for t in (0.0, 12.3456, 1e5 + 0.01):
        due = live._aligned(t)
        assert t <= due < t + live.dt + 1e-9
        off = (due / live.dt - live.phase) % 1.0
        assert min(off, 1.0 - off) < 1e-6  # on this session's phase of the grid
    client.post(f"/api/sessions/{ids[1]}/end", headers=headers)
    assert registry.get(ids[1]) is None or registry.get(ids[1]).state.value == "ended"
    nxt = registry.get(new_session(client, headers, seed=9))
    assert nxt.phase == 0.5  # the ended session's slot is free again
