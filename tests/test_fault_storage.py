"""Storage faults, short versions (the long ones: ``python -m bench.faults_storage``).

- PostgreSQL restarted mid-session (a throw-away server of this test's own, stopped with
  ``pg_ctl stop -m fast`` and started again): nothing lost, a session keeps ticking, one
  whose new episode row needs the database holds until it is back, refused state writes
  are kept and written later.
- The database refusing writes for long (SQLite's real "database or disk is full", made
  with ``PRAGMA max_page_count``): sessions hold at the write buffer's bound instead of
  dropping ticks, clients get ``storage_unavailable``, health says ``degraded``, REST writes
  answer 503; when writes succeed again the backlog is flushed and the sessions resume.
- The writer's bound and back-off on an injected clock.
- SIGKILL of a real server process: what is stored is a gap-free prefix of what clients
  saw, short by at most about one write batch.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
from pathlib import Path
from typing import Any

import psycopg.errors as pg
import pytest
import waits
from db_servers import running_postgres
from service_client import guest, hello, is_error, is_type, migrate, new_session, open_client
from service_client import recv_until as recv
from sqlalchemy import Engine, event, exc, func, select
from sqlalchemy.orm import Session
from sqlalchemy.pool import StaticPool
from test_writer_paths import _samples  # the writer tests' realistic ticks

from backend.core.db import make_engine
from backend.protocol import Action, ErrorCode
from backend.sessions.factory import SessionSpec
from backend.sessions.live import STORAGE_RESUMED_EVENT
from backend.sessions.registry import SessionRegistry
from backend.storage.models import Base, Episode, PlaySession, SampleRecord, SessionState
from backend.storage.writer import SampleWriter, is_transient
from bench.faults_storage import count_found, set_read_only, sigkill_run


class Observer:
    """A client as the session sees it (the ``Subscriber`` protocol), keeping what it got."""

    def __init__(self) -> None:
        self.events: list[list[str]] = []
        self.notices: list[ErrorCode] = []
        self.closed: ErrorCode | None = None

    def push_frame(self, text: str) -> None:
        self.events.append(json.loads(text)["events"])

    def session_closed(self, code: ErrorCode, message: str) -> None:
        self.closed = code

    def session_notice(self, code: ErrorCode, message: str) -> None:
        assert message
        self.notices.append(code)


def _ticks(engine: Engine, db_id: int) -> list[int]:
    with Session(engine) as db:
        return list(
            db.scalars(
                select(SampleRecord.tick)
                .where(SampleRecord.session_id == db_id)
                .order_by(SampleRecord.tick)
            )
        )


class DiskFull:
    """Makes an SQLite engine refuse writes for real while ``on``: every checked-out
    connection gets ``PRAGMA max_page_count`` = its current size ("database or disk is
    full" once a write needs a new page; reads and in-place updates still work), or with
    ``readonly`` ``PRAGMA query_only`` ("attempt to write a readonly database", every
    write)."""

    def __init__(self, engine: Engine, readonly: bool = False) -> None:
        self.on = False
        self.readonly = readonly
        event.listen(engine, "checkout", self._checkout)

    def _checkout(self, dbapi_conn: Any, _rec: Any, _proxy: Any) -> None:
        cur = dbapi_conn.cursor()
        if self.readonly:
            cur.execute(f"PRAGMA query_only = {int(self.on)}")
        else:
            cur.execute(f"PRAGMA max_page_count = {1 if self.on else 1_000_000_000}")
        cur.close()


def test_postgres_restart_mid_session_loses_nothing():
    spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=5)
    with running_postgres() as server:
        url = migrate(server.create_database("rgame_restart"))
        engine = make_engine(url)  # pool_pre_ping: stale connections are replaced
        writer = SampleWriter(engine, batch_size=16, flush_interval=0.1)

        async def main() -> dict[str, Any]:
            reg = SessionRegistry(engine, writer, flush_poll=0.02)
            await reg.start()
            a, b = await reg.create(spec, None), await reg.create(spec, None)
            oa, ob = Observer(), Observer()
            await a.attach(oa)
            await b.attach(ob)
            # several COPY flushes: the pooled connection has its staging table
            await waits.until(lambda: writer.written >= 48)
            await asyncio.to_thread(server.halt, "fast")
            t_down = a.ticks
            a.submit_action(Action(frame=a.newest_frame, action=[0.25]))
            await waits.until(lambda: writer.failing)
            b.request_episode(None, None, True)  # its new episode row needs the database
            await waits.until(lambda: b.storage_held)
            await a.pause()  # a state write the database refuses: kept for later
            await a.resume()
            await waits.ticks(a, t_down + 45, 20)  # a ticks on through the outage
            assert not a.storage_held and not writer.held
            st = reg.storage_status()
            # kept: b's episode end, a's state
            assert not st["ok"] and st["row_writes_pending"] == 2 and st["sessions_held"] == 1
            held_at = b.ticks
            await waits.ticks(a, a.ticks + 9)  # while a ticks on, b is held: no tick
            assert b.ticks == held_at  # without its episode row
            await asyncio.to_thread(server.restart)
            await waits.until(lambda: reg.storage_status()["ok"] and not b.storage_held)
            await waits.ticks(b, held_at + 15, 20)
            await waits.until(lambda: writer.written > 0)
            assert a.storage_holds == 0 and b.storage_holds == 1
            assert oa.notices == [] and ob.notices == [ErrorCode.STORAGE_UNAVAILABLE]
            assert any(STORAGE_RESUMED_EVENT in ev for ev in ob.events)
            assert not any(STORAGE_RESUMED_EVENT in ev for ev in oa.events)
            # Then the database turns read-only (SQLSTATE 25006 on every write of a new
            # connection); once it is writable again, retries must not stay stuck on the
            # connections opened meanwhile, which PostgreSQL keeps read-only.
            await asyncio.to_thread(set_read_only, server.url, url, True)
            await waits.until(lambda: "read-only" in (writer.last_error or ""))
            await asyncio.to_thread(set_read_only, server.url, url, False)
            await waits.until(lambda: not writer.failing and writer.pending < 16)
            await reg.shutdown()
            return {"a": (a.db_id, a.ticks), "b": (b.db_id, b.ticks), "b_episode_tick": held_at}

        out = asyncio.run(main())
        for db_id, n in (out["a"], out["b"]):
            assert _ticks(engine, db_id) == list(range(n))  # each tick exactly once
        with Session(engine) as db:
            b_id = out["b"][0]
            eps = db.scalars(
                select(Episode).where(Episode.session_id == b_id).order_by(Episode.number)
            ).all()
            assert [e.number for e in eps] == [0, 1]
            assert eps[0].success is True and eps[0].end_tick == out["b_episode_tick"] - 1
            assert eps[1].start_tick == out["b_episode_tick"]
            late = db.scalars(
                select(SampleRecord.episode_id).where(
                    SampleRecord.session_id == b_id, SampleRecord.tick >= out["b_episode_tick"]
                )
            ).all()
            assert late and set(late) == {eps[1].id}
            for db_id, _ in (out["a"], out["b"]):
                assert db.get(PlaySession, db_id).state is SessionState.ENDED
        engine.dispose()


def test_disk_full_holds_sessions_then_flushes_backlog_and_resumes(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'full.db'}")
    engine = make_engine(url)
    full = DiskFull(engine)
    bound = 40
    writer = SampleWriter(engine, batch_size=8, flush_interval=0.05, max_pending=bound)
    spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=7)

    async def main() -> list[tuple[int, int]]:
        reg = SessionRegistry(engine, writer, flush_poll=0.02)
        await reg.start()
        sessions = [await reg.create(spec, None) for _ in range(2)]
        observers = [Observer() for _ in sessions]
        for s, o in zip(sessions, observers, strict=True):
            await s.attach(o)
        await waits.until(lambda: writer.written >= 16)
        full.on = True
        await waits.until(lambda: all(s.storage_held for s in sessions))
        st = reg.storage_status()
        assert not st["ok"] and st["held"] and st["sessions_held"] == 2
        assert "full" in st["last_error"]
        frozen = [s.ticks for s in sessions]
        # held: while the writer tries (and fails) another flush, no tick, no sample, and
        # the buffer stays at its bound
        failed = writer.failures
        await waits.until(lambda: writer.failures > failed)
        assert [s.ticks for s in sessions] == frozen
        assert bound <= writer.pending <= bound + len(sessions)
        assert all(o.notices == [ErrorCode.STORAGE_UNAVAILABLE] for o in observers)
        full.on = False
        await waits.until(lambda: not any(s.storage_held for s in sessions))
        for s, f in zip(sessions, frozen, strict=True):
            await waits.ticks(s, f + 10, 20)
        assert reg.storage_status()["ok"]
        for o in observers:
            assert sum(STORAGE_RESUMED_EVENT in ev for ev in o.events) == 1
        await reg.shutdown()
        return [(s.db_id, s.ticks) for s in sessions]

    for db_id, n in asyncio.run(main()):
        assert _ticks(engine, db_id) == list(range(n))
    engine.dispose()


def test_a_session_ended_while_holding_for_its_episode_row_ends_cleanly(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'ro.db'}")
    engine = make_engine(url)
    readonly = DiskFull(engine, readonly=True)
    writer = SampleWriter(engine, batch_size=8, flush_interval=0.05)
    spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=9)

    async def main() -> tuple[int, int, int]:
        reg = SessionRegistry(engine, writer, flush_poll=0.02)
        await reg.start()
        s = await reg.create(spec, None)
        await s.start()
        await waits.until(lambda: writer.written >= 8)
        readonly.on = True
        s.request_episode(None, None, False)
        await waits.until(lambda: s.storage_held)
        boundary = s.loop.frame
        await reg.end(s.public_id)  # not a failure: it ends, its last rows wait
        assert s.state is SessionState.ENDED and s.error is None and not s.storage_held
        assert reg.storage_status()["row_writes_pending"] == 2  # episode end, ended state
        readonly.on = False
        await waits.until(lambda: reg.storage_status()["ok"] and writer.pending == 0)
        await reg.shutdown()
        return s.db_id, s.ticks, boundary

    db_id, n, boundary = asyncio.run(main())
    assert _ticks(engine, db_id) == list(range(n)) and n == boundary
    with Session(engine) as db:
        assert db.get(PlaySession, db_id).state is SessionState.ENDED
        (ep,) = db.scalars(select(Episode).where(Episode.session_id == db_id)).all()
        assert ep.end_tick == boundary - 1 and ep.success is False
    engine.dispose()


def test_writer_bound_and_back_off_on_an_injected_clock(tmp_path: Path):
    engine = make_engine(migrate(f"sqlite:///{tmp_path / 'w.db'}"))
    full = DiskFull(engine)
    now = [0.0]
    w = SampleWriter(
        engine,
        batch_size=2,
        flush_interval=1.0,
        clock=lambda: now[0],
        max_pending=1000,
        max_backlog_seconds=5.0,
        retry_base=0.125,  # binary fractions: the clock sums exactly
        retry_max=0.5,
    )
    with Session(engine) as db:
        s = PlaySession(platform="virtual", learner_kind="sogp")
        db.add(s)
        db.commit()
        sid = s.id
    samples = iter(_samples(400, seed=3))
    full.on = True
    for _ in range(300):  # enough rows to need new pages
        w.add(next(samples), session_id=sid)
    assert w.due() and w.status()["ok"]
    delays = []
    for _ in range(4):
        with pytest.raises(Exception, match="full"):
            w.flush()
        t0 = now[0]
        while not w.due():
            now[0] += 0.0625
        delays.append(now[0] - t0)
    assert delays == [0.125, 0.25, 0.5, 0.5]  # exponential, capped
    assert w.pending == 300 and w.written == 0 and w.failures == 4 and not w.held
    now[0] = 5.0  # failing for max_backlog_seconds
    st = w.status()
    assert w.held and not st["ok"] and st["failing_seconds"] == 5.0 and st["failed_flushes"] == 4
    full.on = False
    assert w.flush() == 300 and not w.held and w.status()["ok"] and w.failures == 0
    assert _ticks(engine, sid) == list(range(300))
    w2 = SampleWriter(engine, batch_size=10_000, max_pending=5)
    for _ in range(5):
        w2.add(next(samples), session_id=sid)
    assert w2.held  # the row bound holds without any failure too
    engine.dispose()


def test_clients_see_the_hold_health_degrades_and_rest_writes_get_503(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'app.db'}")
    # DiskFull acts on the app engine's connections: the samples written in this process
    # (the writer process's faults: tests/test_writer_process.py).
    c = open_client(
        url,
        write_batch_size=8,
        write_interval_seconds=0.05,
        write_max_pending_rows=30,
        write_sqlite_process=False,
    )
    try:
        full = DiskFull(c.app.state.engine, readonly=True)
        token, headers = guest(c)
        sid = new_session(c, headers)
        with c.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(token))
            recv(ws, is_type("welcome"))
            recv(ws, lambda m: m.type == "frame" and m.frame >= 20)
            assert c.get("/api/health").json()["status"] == "ok"
            full.on = True
            err = recv(ws, is_error("storage_unavailable"))
            assert not err.fatal
            health = c.get("/api/health").json()
            assert health["status"] == "degraded"
            assert health["storage"]["sessions_held"] == 1 and not health["storage"]["ok"]
            # ROGER runs in a process of its own (the default RGAME_LEARNER_PROCESS_KINDS):
            # a session whose row the database refuses must not leave it behind
            body = {"platform": "virtual", "learner_kind": "roger"}
            r = c.post("/api/sessions", json=body, headers=headers)
            assert r.status_code == 503 and "database" in r.json()["detail"]
            assert r.headers["retry-after"] == "1"
            assert multiprocessing.active_children() == []
            full.on = False
            resumed = recv(ws, lambda m: m.type == "frame" and STORAGE_RESUMED_EVENT in m.events)
            recv(ws, lambda m: m.type == "frame" and m.frame >= resumed.frame + 10)
            waits.until_sync(lambda: c.get("/api/health").json()["status"] == "ok", 10)
        live = c.app.state.registry.get(sid)
        db_id, n = live.db_id, live.ticks
        c.post(f"/api/sessions/{sid}/end", headers=headers)
    finally:
        c.__exit__(None, None, None)
    engine = make_engine(url)
    stored = _ticks(engine, db_id)
    assert stored[:n] == list(range(n))  # every tick up to the last one seen, none twice
    assert len(stored) == len(set(stored))
    engine.dispose()


def test_sigkill_loses_at_most_about_one_batch(tmp_path: Path):
    batch = 30
    run = sigkill_run(tmp_path, sessions=2, seconds=3.0, batch_size=batch, flush_interval=3600.0)
    found = count_found(run["database_url"], run["results"])
    assert found["sessions"] == 2 and found["ticks_seen"] > 2 * 30  # the bots saw frames
    assert found["gaps"] == 0  # what is stored is a prefix of each session's ticks
    # lost: the buffered rows (< batch + what arrives within one flush poll) and the batch
    # in flight; generous, the machine is shared
    assert 0 <= found["ticks_lost"] <= 2 * batch
    assert found["ticks_found"] == found["ticks_seen"] - found["ticks_lost"]
    assert found["actions_acked"] > 2 * 30 and found["actions_duplicated"] == 0
    assert 0 <= found["actions_acked"] - found["actions_found"] <= 2 * batch
    with Session(e := make_engine(run["database_url"])) as db:
        assert db.scalar(select(func.count()).select_from(SampleRecord)) >= found["ticks_found"]
    e.dispose()


def test_transient_errors_are_told_from_bugs():
    def wrapped(cls: type[exc.DBAPIError], orig: Exception) -> exc.DBAPIError:
        return cls("INSERT INTO samples ...", {}, orig)

    # outages: retried (the writer keeps its rows, row writes are kept)
    assert is_transient(wrapped(exc.OperationalError, pg.AdminShutdown("terminating")))
    assert is_transient(wrapped(exc.InternalError, pg.ReadOnlySqlTransaction("read-only")))
    assert is_transient(wrapped(exc.OperationalError, pg.DiskFull("no space left")))
    assert is_transient(exc.TimeoutError("QueuePool limit reached"))
    # bugs: not retried
    assert not is_transient(wrapped(exc.IntegrityError, pg.UniqueViolation("duplicate")))
    assert not is_transient(wrapped(exc.ProgrammingError, pg.UndefinedTable("no table")))
    assert not is_transient(ValueError("not a database error"))


def test_a_failed_flush_keeps_an_in_memory_database():
    # Discarding the connection a flush failed on would delete an in-memory database.
    engine = make_engine("sqlite://", poolclass=StaticPool)
    Base.metadata.create_all(engine)
    with Session(engine) as db:
        s = PlaySession(platform="virtual", learner_kind="sogp")
        db.add(s)
        db.commit()
        sid = s.id
    fail = [True]

    @event.listens_for(engine, "before_cursor_execute")
    def refuse(conn, cursor, statement, params, context, executemany):
        if fail[0] and statement.lstrip().upper().startswith("INSERT INTO SAMPLES"):
            fail[0] = False
            raise exc.OperationalError(statement, params, RuntimeError("disk I/O error"))

    w = SampleWriter(engine, batch_size=10)
    for sample in _samples(20, seed=4):
        w.add(sample, session_id=sid)
    with pytest.raises(exc.OperationalError):
        w.flush()
    assert w.flush() == 20 and _ticks(engine, sid) == list(range(20))
    engine.dispose()
