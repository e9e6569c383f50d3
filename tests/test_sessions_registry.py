"""The session registry without the web layer: sessions tick on their own, shutdown ends
them and flushes every tick exactly once, sessions left without a client (paused, never
joined, running alone) are ended, a failing learner ends only its own session."""

from __future__ import annotations

import asyncio

import numpy as np
import waits
from service_client import sqlite_url
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.protocol import Action
from backend.sessions.factory import SessionSpec
from backend.sessions.registry import SessionRegistry
from backend.sessions.ticker import ManualTicker
from backend.storage.models import PlaySession, SampleRecord, SessionState
from backend.storage.writer import SampleWriter

__all__ = ["sqlite_url"]  # fixture


def _rows(url: str, db_id: int) -> list[SampleRecord]:
    engine = create_engine(url)
    with Session(engine) as db:
        out = db.scalars(
            select(SampleRecord).where(SampleRecord.session_id == db_id).order_by(SampleRecord.tick)
        ).all()
    engine.dispose()
    return list(out)


def _state(url: str, db_id: int) -> SessionState:
    engine = create_engine(url)
    with Session(engine) as db:
        s = db.get(PlaySession, db_id).state
    engine.dispose()
    return s


def test_shutdown_ends_sessions_and_flushes_every_tick(sqlite_url: str):
    engine = make_engine(sqlite_url)
    # a batch far larger than the run: nothing is flushed before shutdown
    writer = SampleWriter(engine, batch_size=100_000, flush_interval=3600)

    async def main() -> tuple[list[int], list[int]]:
        reg = SessionRegistry(engine, writer, flush_poll=0.05)
        await reg.start()
        spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=3)
        a = await reg.create(spec, None)
        b = await reg.create(spec, None)
        await a.start()
        await b.start()
        for k in range(10):  # demonstrate on a only
            await waits.ticks(a, k + 1)
            a.submit_action(Action(frame=a.newest_frame, action=[0.5]))
        await waits.ticks(b, 10)
        assert writer.pending > 0 and writer.written == 0
        await reg.shutdown()
        return [a.db_id, b.db_id], [a.ticks, b.ticks]

    ids, ticks = asyncio.run(main())
    for db_id, n in zip(ids, ticks, strict=True):
        rows = _rows(sqlite_url, db_id)
        assert [r.tick for r in rows] == list(range(n))
        assert _state(sqlite_url, db_id) is SessionState.ENDED
    demo = [r for r in _rows(sqlite_url, ids[0]) if r.demonstrator_action is not None]
    assert demo and all(np.allclose(r.demonstrator_action, [0.5]) for r in demo)
    assert all(r.demonstrator_action is None for r in _rows(sqlite_url, ids[1]))
    engine.dispose()


class _Client:
    """A subscriber that ignores what it is sent."""

    def push_frame(self, text: str) -> None:
        pass

    def session_closed(self, code: object, message: str) -> None:
        pass

    def session_notice(self, code: object, message: str) -> None:
        pass


def test_idle_paused_sessions_are_ended(sqlite_url: str):
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)

    async def main() -> int:
        # the periodic check is off: end_idle is called here, on the sessions' manual clock
        reg = SessionRegistry(engine, writer, idle_end_seconds=0.2, idle_check_seconds=3600)
        reg.ticker = clock = ManualTicker()
        await reg.start()
        live = await reg.create(SessionSpec(platform="virtual", task=None), None)
        busy = await reg.create(SessionSpec(platform="virtual", task=None), None)
        alone = await reg.create(SessionSpec(platform="virtual", task=None), None)
        await live.start()
        await busy.attach(_Client())  # joined: starts it, and it has a client
        await alone.start()  # running, but nobody is there (resumed over REST)
        while live.ticks < 2:
            await clock.step()
        await live.pause()
        assert await reg.end_idle() == []  # not idle long enough yet: the clock stood still
        never = await reg.create(SessionSpec(platform="virtual", task=None), None)
        since = clock.now()
        driver = asyncio.ensure_future(waits.drive(clock))  # the sessions tick on
        await waits.tick_until(busy, lambda: clock.now() >= since + 0.3)  # idle period over
        ended = [live.public_id, never.public_id, alone.public_id]
        assert sorted(await reg.end_idle()) == sorted(ended)
        assert reg.get(live.public_id) is None and reg.get(busy.public_id) is busy
        assert busy.state is SessionState.RUNNING
        await reg.shutdown()
        driver.cancel()
        return live.db_id

    db_id = asyncio.run(main())
    assert _state(sqlite_url, db_id) is SessionState.ENDED
    engine.dispose()


def test_a_failing_learner_ends_only_its_session(sqlite_url: str):
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)

    async def main() -> tuple[int, str | None]:
        reg = SessionRegistry(engine, writer)
        await reg.start()
        bad = await reg.create(SessionSpec(platform="virtual", task=None), None)
        good = await reg.create(SessionSpec(platform="virtual", task=None), None)
        calls = {"n": 0}
        real = bad.loop.learner.predict

        def flaky(x):
            calls["n"] += 1
            if calls["n"] > 5:
                raise RuntimeError("learner exploded")
            return real(x)

        bad.loop.learner.predict = flaky  # type: ignore[method-assign]
        await bad.start()
        await good.start()
        await asyncio.wait_for(bad.wait_ended(), 10)
        await waits.ticks(good, good.ticks + 4)
        assert good.state is SessionState.RUNNING
        err = bad.error
        await reg.shutdown()
        return bad.db_id, err

    db_id, err = asyncio.run(main())
    assert err is not None and "learner exploded" in err
    rows = _rows(sqlite_url, db_id)
    assert [r.tick for r in rows] == list(range(5))  # the ticks before the fault, once
    assert _state(sqlite_url, db_id) is SessionState.ENDED
