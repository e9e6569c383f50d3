"""The tick as one call (issue 17, item 1): :meth:`DoggedLoop.tick` returns a frozen
:class:`Tick` that is the logged ``samples`` row field by field (straight from the loop and
from a live session, through the real :class:`SampleWriter` into SQLite); a learner in a
worker process gives the same ticks as the same learner in this process; the learner's
abilities are declared, not probed; a live session on a :class:`ManualTicker` ticks
exactly on the manual clock's deadlines, never late, and never sleeps on the real clock."""

from __future__ import annotations

import ast
import asyncio
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import waits
from service_client import sqlite_url
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.learners.base import LearnerHandle
from backend.learners.registry import learner_class
from backend.loop import DoggedLoop, HumanDemonstrator, Sample, Source, Tick, TickInput
from backend.protocol import Action, ErrorCode, Frame, parse_server_message
from backend.sessions import ticker as ticker_module
from backend.sessions.factory import SessionSpec, build_loop, episode_start
from backend.sessions.learner_process import ProcessLearner
from backend.sessions.live import TIME_UP_EVENT, LiveSession
from backend.sessions.registry import SessionRegistry
from backend.sessions.ticker import ManualTicker
from backend.storage.models import VECTOR_DTYPE, Episode, PlaySession, SampleRecord
from backend.storage.writer import SampleWriter

__all__ = ["sqlite_url"]  # fixture

REPO = Path(__file__).resolve().parents[1]

# Every field of the logged record, and the ``samples`` column that holds it.
SAMPLE_COLUMNS = {
    "tick": "tick",
    "episode": "episode_id",  # the episode's row, whose number is the Tick's episode
    "nominal_time": "nominal_time",
    "wall_time": "wall_time",
    "perception": "perception",
    "demonstrator_action": "demonstrator_action",
    "demonstrator_frame": "frame_answered",
    "learner_action": "learner_action",
    "learner_confidence": "learner_confidence",
    "source": "source",
    "confidence": "confidence",
    "intervention": "intervention",
    "demonstration_requested": "demonstration_requested",
    "applied_action": "applied_action",
    "learned": "learned",
    "sim_version": "sim_version",
    "sim_state": "sim_state",
    "info": "info",
}
VECTORS = ("perception", "demonstrator_action", "learner_action", "applied_action")


def _jsonable(x: Any) -> Any:
    """``x`` as it comes back from a JSON column."""

    def plain(o: Any) -> Any:
        return o.tolist() if isinstance(o, np.ndarray) else o.item()

    return None if x is None else json.loads(json.dumps(x, default=plain))


def test_the_record_and_the_table_have_the_same_fields():
    # A field added to the record or a column added to the table must be compared here too.
    assert {f.name for f in dataclasses.fields(Sample)} == set(SAMPLE_COLUMNS)
    assert set(SampleRecord.__table__.columns.keys()) == {
        "id",
        "session_id",
        *SAMPLE_COLUMNS.values(),
    }
    # the Tick is the record plus what the session publishes
    extra = {f.name for f in dataclasses.fields(Tick)} - set(SAMPLE_COLUMNS)
    assert extra == {"next_perception", "reaction_lag"}


def _assert_row_is_tick(row: SampleRecord, tick: Tick, episode_ids: dict[int, int]) -> None:
    """Every column of ``row`` against the Tick's field (vectors as stored: float32)."""
    assert row.tick == tick.tick
    assert row.episode_id == episode_ids[tick.episode]
    assert row.nominal_time == tick.nominal_time
    assert row.wall_time == tick.wall_time
    for name in VECTORS:
        stored, made = getattr(row, name), getattr(tick, name)
        if made is None:
            assert stored is None, (tick.tick, name)
        else:
            np.testing.assert_array_equal(stored, np.asarray(made, dtype=VECTOR_DTYPE))
    assert row.frame_answered == tick.demonstrator_frame
    assert row.learner_confidence == tick.learner_confidence
    assert row.source is tick.source
    assert row.confidence == tick.confidence
    assert row.intervention is tick.intervention
    assert row.demonstration_requested is tick.demonstration_requested
    assert row.learned is tick.learned
    assert row.sim_version == tick.sim_version
    assert row.sim_state == _jsonable(tick.sim_state)
    assert row.info == _jsonable(tick.info)
    # the reaction lag: the row's tick minus the frame its demonstration answered, and the
    # Tick names it on the first tick that applies that answer
    if row.frame_answered is None:
        assert tick.lag is None and tick.reaction_lag is None
    else:
        assert row.tick - row.frame_answered == tick.lag
        assert tick.reaction_lag in (None, tick.lag)


def _rows(engine: Any, session_id: int) -> list[SampleRecord]:
    with Session(engine) as db:
        return list(
            db.scalars(
                select(SampleRecord)
                .where(SampleRecord.session_id == session_id)
                .order_by(SampleRecord.tick)
            )
        )


def _episode_ids(engine: Any, session_id: int) -> dict[int, int]:
    with Session(engine) as db:
        eps = db.scalars(select(Episode).where(Episode.session_id == session_id))
        return {e.number: e.id for e in eps}


def _teach(loop: DoggedLoop, human: HumanDemonstrator, n: int, seed: int) -> list[Tick]:
    """``n`` ticks of a human answering most frames (some late, some twice, some released),
    each tick told the seqs it took in."""
    rng, space, seq, out = np.random.default_rng(seed), human.space, 0, []
    for k in range(n):
        seqs, demo_seq = [], None
        for _ in range(int(rng.integers(0, 3))):  # 0..2 messages since the last tick
            seq += 1
            seqs.append(seq)
            late = int(rng.integers(0, 3)) if k > 2 else 0
            if human.submit(space.from_unit(rng.uniform(-1, 1, len(space))), loop.frame - late):
                demo_seq = seq
        out.append(loop.tick(TickInput(tuple(seqs), demo_seq)))
        if k % 17 == 16:
            human.release()
    return out


def test_a_tick_is_the_logged_row_field_by_field(sqlite_url: str):
    engine = make_engine(sqlite_url)
    spec = SessionSpec(
        platform="aibo", task="goalie", demonstrator="human", seed=11, snapshot_every=7
    )
    loop, human, _ = build_loop(spec)
    assert human is not None
    with Session(engine) as db, db.begin():
        row = PlaySession(platform="aibo", task="goalie", learner_kind="sogp")
        db.add(row)
        db.flush()
        sid = row.id
        eps = [Episode(session_id=sid, number=n, start_tick=0) for n in range(2)]
        db.add_all(eps)
        db.flush()
        episode_ids = {e.number: e.id for e in eps}
    writer = SampleWriter(engine, batch_size=100_000, flush_interval=3600)
    ticks = _teach(loop, human, 40, seed=1)
    loop.reset(seed=12, start=episode_start(spec, 1, None, 12))  # a second episode
    ticks += _teach(loop, human, 30, seed=2)
    for t in ticks:
        writer.add(t, session_id=sid, episode_id=episode_ids[t.episode])
    assert writer.flush() == len(ticks)

    rows = _rows(engine, sid)
    assert [r.tick for r in rows] == [t.tick for t in ticks] == list(range(70))
    for r, t in zip(rows, ticks, strict=True):
        _assert_row_is_tick(r, t, episode_ids)
    # the run covered what the comparison is about
    assert {t.episode for t in ticks} == {0, 1}
    sources = {t.source for t in ticks}
    assert Source.DEMONSTRATOR in sources and len(sources) >= 2
    assert any(t.sim_state is not None for t in ticks)
    assert any(t.lag for t in ticks) and any(t.reaction_lag == 0 for t in ticks)
    assert any(t.info.get("action_seqs") for t in ticks)
    assert any("demonstrator_seq" in t.info for t in ticks)
    engine.dispose()


class Client:
    """A connected client as the session sees it: every frame, with how many ticks the
    session had recorded when it came."""

    def __init__(self, recorded: list[Tick]) -> None:
        self._recorded = recorded
        self.frames: list[tuple[int, Frame]] = []
        self.notices: list[ErrorCode] = []

    def push_frame(self, text: str) -> None:
        msg = parse_server_message(text)
        assert isinstance(msg, Frame)
        self.frames.append((len(self._recorded), msg))

    def session_closed(self, code: ErrorCode, message: str) -> None:
        pass

    def session_notice(self, code: ErrorCode, message: str) -> None:
        self.notices.append(code)


def _recording(live: LiveSession) -> list[Tick]:
    """The Ticks the session hands its recorder, in order (the recorder still writes them)."""
    made: list[Tick] = []
    record = live.recorder.record

    def keep(tick: Tick) -> bool:
        made.append(tick)
        return record(tick)

    live.recorder.record = keep  # type: ignore[method-assign]
    return made


def test_a_live_session_logs_each_tick_as_the_loop_made_it(sqlite_url: str):
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine, batch_size=100_000, flush_interval=3600)
    spec = SessionSpec(platform="aibo", task="ugs", demonstrator="human", seed=4, trial_seconds=1)
    n = 75  # two and a half one-second trials

    async def main() -> tuple[LiveSession, list[Tick], Client, dict[int, int]]:
        reg = SessionRegistry(engine, writer)
        reg.ticker = clock = ManualTicker()
        await reg.start()
        live = await reg.create(spec, None)
        made = _recording(live)
        client = Client(made)
        await live.attach(client)
        rng, space = np.random.default_rng(3), live.actuation_space
        for k in range(n):
            await clock.step()  # tick k is due
            await waits.ticks(live, k + 1)
            if k % 4 != 3:  # most frames are answered, some one frame late
                frame = live.newest_frame - (k % 3 == 0)
                action = space.from_unit(rng.uniform(-1, 1, len(space))).tolist()
                live.submit_action(Action(frame=frame, action=action, seq=k))
        driver = asyncio.ensure_future(waits.drive(clock))  # wakes the tick task to end
        await reg.end(live.public_id)  # ends it and flushes
        await reg.shutdown()
        driver.cancel()
        return live, made, client, _episode_ids(engine, live.db_id)

    live, made, client, episode_ids = asyncio.run(main())
    assert live.ticks == len(made) == n
    rows = _rows(engine, live.db_id)
    assert [r.tick for r in rows] == [t.tick for t in made] == list(range(n))
    for r, t in zip(rows, made, strict=True):
        _assert_row_is_tick(r, t, episode_ids)
    assert [t.episode for t in made] == [k // 30 for k in range(n)]  # the trial clock
    # the seqs sent after tick k are taken in by tick k + 1, and named in its row
    for k, t in enumerate(made[1:]):
        assert t.info.get("action_seqs") == ([k] if k % 4 != 3 else None)
    assert any(t.info.get("demonstrator_seq") is not None for t in made)
    lags = [t.reaction_lag for t in made if t.reaction_lag is not None]
    assert lags and list(live.lags) == lags and max(lags) > 0
    # the frame published after each tick is built from it; the session's own events go
    # into the frame, not into the Tick (nor its row)
    after = {}
    for recorded, f in client.frames:
        after.setdefault(recorded, f)  # a new episode's first frame comes after its tick's
    for i, t in enumerate(made):
        f = after[i + 1]
        assert f.frame == t.next_frame and f.episode == t.episode
        np.testing.assert_array_equal(f.perception, t.next_perception)
        assert f.source is t.source and f.confidence == pytest.approx(t.confidence)
        assert (TIME_UP_EVENT in f.events) is (i % 30 == 29)
        assert TIME_UP_EVENT not in t.events
    assert client.notices == []
    engine.dispose()


def _run(loop: DoggedLoop, spec: SessionSpec, n: int) -> list[Tick]:
    out = [loop.tick(TickInput((k,), None)) for k in range(n)]
    loop.reset(seed=spec.seed + 1, start=episode_start(spec, 1, None, spec.seed + 1))
    return out + [loop.tick() for _ in range(n)]


@pytest.mark.parametrize(("kind", "params"), [("sogp", {}), ("roger", {"particles": 3})])
def test_a_learner_process_gives_the_same_ticks_as_the_learner_in_process(
    kind: str, params: dict[str, Any]
):
    spec = SessionSpec(
        platform="aibo",
        task="goalie",
        demonstrator="hcc",
        learner_kind=kind,
        learner_params=params,
        seed=5,
        snapshot_every=10,
    )
    here, _, _ = build_loop(spec)
    there, _, _ = build_loop(spec, own_process=True)
    try:
        assert isinstance(there.learner, ProcessLearner) and there.learner.in_own_process
        a, b = _run(here, spec, 30), _run(there, spec, 30)
        assert len(a) == len(b) == 60
        for x, y in zip(a, b, strict=True):
            for f in dataclasses.fields(Tick):
                if f.name == "wall_time":  # the one clock read: when the tick was applied
                    continue
                u, v = getattr(x, f.name), getattr(y, f.name)
                if isinstance(u, np.ndarray) or isinstance(v, np.ndarray):
                    np.testing.assert_array_equal(u, v, err_msg=f"tick {x.tick}: {f.name}")
                else:
                    assert _jsonable(u) == _jsonable(v), (x.tick, f.name)
        assert {t.source for t in a} >= {Source.DEMONSTRATOR}
        assert here.learner.n_seen_ == there.learner.n_seen_ == here.updates > 0
        assert here.learner.introspect() == there.learner.introspect()
    finally:
        there.learner.close()


def test_a_tick_is_immutable():
    loop, human, _ = build_loop(SessionSpec(platform="virtual", task=None, demonstrator="human"))
    assert human is not None
    human.submit(np.array([0.5]), frame=0)
    t = loop.tick(TickInput((1,), 1))
    assert t.source is Source.DEMONSTRATOR
    for f in dataclasses.fields(Tick):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(t, f.name, getattr(t, f.name))
    # no new attributes either (slots; CPython's frozen + slots __setattr__ of a subclass
    # says so with a TypeError rather than FrozenInstanceError)
    with pytest.raises((AttributeError, TypeError)):
        t.note = "anything"  # type: ignore[attr-defined]
    vectors = (t.perception, t.next_perception, t.learner_action, t.applied_action)
    assert t.demonstrator_action is not None
    for v in (*vectors, t.demonstrator_action):
        assert not v.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            v[0] = 0.0
    kept = [v.copy() for v in vectors]
    info = json.dumps(t.info)
    for _ in range(3):  # later ticks leave it as it was
        loop.tick()
    for v, k in zip(vectors, kept, strict=True):
        np.testing.assert_array_equal(v, k)
    assert json.dumps(t.info) == info
    changed = dataclasses.replace(t, reaction_lag=7)  # a changed record is a new one
    assert changed.reaction_lag == 7 and t.reaction_lag == 0


def _calls(path: Path) -> list[tuple[str, int, int]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [
        (node.func.id, len(node.args), node.lineno)
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
    ]


def test_learner_abilities_are_declared_not_probed():
    # No guessing in the loop and the sessions: no hasattr, no getattr with a fallback.
    files = sorted((REPO / "backend" / "loop").glob("*.py"))
    files += sorted((REPO / "backend" / "sessions").glob("*.py"))
    probes = [
        f"{p.relative_to(REPO)}:{line}: {name}"
        for p in files
        for name, n_args, line in _calls(p)
        if name == "hasattr" or (name == "getattr" and n_args == 3)
    ]
    assert probes == []
    # every ability the sessions use is on the learner interface, for both kinds of learner
    klass = learner_class("sogp")
    local = klass(2, 1, seed=0)
    remote = ProcessLearner(klass(2, 1, seed=0))
    try:
        for h in (local, remote):
            assert isinstance(h, LearnerHandle)
            assert h.kind == "sogp" and (h.in_dim, h.out_dim) == (2, 1)
            h.update(np.array([0.1, 0.2]), np.array([0.3]))
            assert h.n_seen_ == 1 and h.introspect()["points_seen"] == 1
            assert isinstance(h.snapshot(), bytes) and h.alive and h.exitcode is None
        assert local.in_own_process is False and local.pid is None
        local.kill()  # nothing to stop in this process
        local.close()
        assert local.alive
        assert remote.in_own_process is True and isinstance(remote.pid, int)
    finally:
        remote.close()
    assert not remote.alive and remote.exitcode == 0


def test_a_session_on_a_manual_clock_ticks_on_its_deadlines_and_never_late(
    sqlite_url: str, monkeypatch: pytest.MonkeyPatch
):
    async def never(self: Any, t: float) -> None:
        raise AssertionError("slept on the real clock")

    monkeypatch.setattr(ticker_module.MonotonicTicker, "sleep_until", never)
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)
    n = 120  # four seconds of 30 Hz ticks

    async def main() -> tuple[LiveSession, list[float], ManualTicker]:
        reg = SessionRegistry(engine, writer)
        reg.ticker = clock = ManualTicker(start=1000.0)
        await reg.start()
        spec = SessionSpec(platform="virtual", task=None, demonstrator="none", seed=2)
        live = await reg.create(spec, None)
        at: list[float] = []
        record = live.recorder.record

        def stamp(tick: Tick) -> bool:
            at.append(clock.now())
            return record(tick)

        live.recorder.record = stamp  # type: ignore[method-assign]
        await live.start()
        driver = asyncio.ensure_future(waits.drive(clock))
        await waits.ticks(live, n)
        await live.pause()
        await reg.shutdown()
        driver.cancel()
        return live, at, clock

    live, at, clock = asyncio.run(main())
    assert live.ticks == len(at) >= n
    # tick k at t0 + k·dt on the manual clock, t0 the first period boundary a period on
    t0, dt = at[0], live.dt
    assert 1000.0 + dt <= t0 < 1000.0 + 2 * dt + 1e-9
    assert at == [t0 + k * dt for k in range(len(at))]
    assert at[-1] <= clock.now() <= at[-1] + dt  # it moved only as far as the ticks needed
    # every tick started exactly on time: zero lateness, no overrun
    assert len(live.lateness_ms) > 0 and set(live.lateness_ms) == {0.0}
    lateness = live.status()["tick_lateness_ms"]
    assert lateness["max"] == 0.0 and lateness["over_budget"] == 0
    assert live.overruns == 0
    assert [r.tick for r in _rows(engine, live.db_id)] == list(range(live.ticks))
    engine.dispose()
