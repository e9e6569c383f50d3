"""Process-side faults inside one server process (the registry and the app, no uvicorn):

- a learner that raises ends only its own session — in the event loop (inline), in the
  thread pool and in a worker process (an update the worker rejects), and when the worker
  process is killed — with a ``learner_failed`` error to its client, the learner's last
  state saved as a policy (none when the process died, and the message says so), and
  every tick before the failure stored once; the other session keeps ticking;
- the drain ends every session with its learner saved as a policy (a ROGER worker's too),
  tells the clients ``server_shutting_down`` naming the policy, refuses new sessions and
  joins, and is bounded: a learner that never answers its snapshot is given up;
- the SIGTERM handler drains before handing the signal to the server's own handler, a
  repeated SIGTERM waits for the drain, a second SIGINT is handed on at once; a learner
  worker outlives both signals.

The failing learners are test-only kinds registered for the test (a SOGP whose update
raises after ``explode_after`` updates, one whose ``snapshot`` blocks); for the worker-process
case the worker is forked, so it knows the test kind.
"""

from __future__ import annotations

import asyncio
import os
import signal
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import waits
from service_client import guest, hello, is_error, new_session, open_client, recv_until, sqlite_url
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.learners import registry as learner_registry
from backend.learners.sogp import SOGP, SOGPConfig
from backend.protocol import Action, ErrorCode
from backend.sessions import learner_process
from backend.sessions.factory import SessionSpec
from backend.sessions.live import LiveSession
from backend.sessions.registry import SessionRegistry
from backend.sessions.snapshot import learner_from_bytes
from backend.storage.models import PlaySession, Policy, SampleRecord, SessionState
from backend.storage.writer import SampleWriter

__all__ = ["sqlite_url"]  # fixture


class ExplodingConfig(SOGPConfig):
    explode_after: int = 5


class ExplodingSOGP(SOGP):
    """SOGP whose update raises (before changing anything) once it has ``explode_after``
    points."""

    kind = "test_exploding"
    Config = ExplodingConfig

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        if self.n_seen_ >= self.config.explode_after:
            raise RuntimeError(f"learner exploded at update {self.n_seen_ + 1}")
        super()._update(x, y)


SAVE_GATE = threading.Event()  # a StuckSOGP's snapshot waits for it


class StuckSOGP(SOGP):
    """SOGP whose ``snapshot`` (what a policy save takes) does not return until
    :data:`SAVE_GATE` is set."""

    kind = "test_stuck"

    def snapshot(self) -> bytes:
        SAVE_GATE.wait(60)
        return super().snapshot()


@pytest.fixture
def test_kinds(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    learner_registry.learner_class("sogp")  # builtins first
    monkeypatch.setitem(learner_registry._KINDS, ExplodingSOGP.kind, ExplodingSOGP)
    monkeypatch.setitem(learner_registry._KINDS, StuckSOGP.kind, StuckSOGP)
    SAVE_GATE.clear()
    yield
    SAVE_GATE.set()


class Client:
    """A connected client as the session sees it: records frames and the closing error."""

    def __init__(self) -> None:
        self.frames = 0
        self.closed: tuple[ErrorCode, str] | None = None

    def push_frame(self, text: str) -> None:
        self.frames += 1

    def session_closed(self, code: ErrorCode, message: str) -> None:
        self.closed = (code, message)


def _ticks(url: str, db_id: int) -> list[int]:
    engine = create_engine(url)
    with Session(engine) as db:
        out = list(
            db.scalars(
                select(SampleRecord.tick)
                .where(SampleRecord.session_id == db_id)
                .order_by(SampleRecord.tick)
            )
        )
    engine.dispose()
    return out


def _policies(url: str, db_id: int) -> list[Policy]:
    engine = create_engine(url)
    with Session(engine) as db:
        out = list(db.scalars(select(Policy).where(Policy.session_id == db_id)))
        db.expunge_all()
    engine.dispose()
    return out


def _spec(kind: str, **params: Any) -> SessionSpec:
    return SessionSpec(
        platform="virtual", task=None, learner_kind=kind, learner_params=params, seed=5
    )


async def _demonstrate(live: LiveSession) -> None:
    """Answer every frame as soon as the tick that made it is done (a human holding an
    action): every tick after the first is demonstrated, so every one is an update."""
    while live.state is not SessionState.ENDED:
        if live.state is SessionState.RUNNING:
            live.submit_action(Action(frame=live.newest_frame, action=[0.3]))
        await live.wait_ticks(live.ticks + 1)  # returns at once once the session has ended


def _failing_session(
    url: str, spec: SessionSpec, process_kinds: tuple[str, ...] = (), kill_worker: bool = False
) -> dict[str, Any]:
    """Run a failing session next to a good one; what the test checks."""
    engine = make_engine(url)
    writer = SampleWriter(engine, batch_size=100_000, flush_interval=3600)

    async def main() -> dict[str, Any]:
        reg = SessionRegistry(engine, writer, process_kinds=process_kinds)
        await reg.start()
        bad = await reg.create(spec, None)
        good = await reg.create(_spec("sogp"), None)
        bad_client, good_client = Client(), Client()
        await bad.attach(bad_client)
        await good.attach(good_client)
        demo = asyncio.ensure_future(_demonstrate(bad))
        if kill_worker:
            await waits.ticks(bad, 15)
            os.kill(bad.status()["learner_pid"], signal.SIGKILL)
        await asyncio.wait_for(bad.wait_ended(), 30)
        assert bad_client.closed is not None
        inline_at_failure = bad.status()["inline"]
        assert bad._failing is not None
        await asyncio.wait_for(bad._failing, 30)  # its end, snapshot and flush are done
        await demo
        await waits.ticks(good, good.ticks + 6)
        out = {
            "bad": bad,
            "good_state": good.state,
            "good_frames": good_client.frames,
            "closed": bad_client.closed,
            "inline": inline_at_failure,
            "written_before_shutdown": writer.written,
        }
        await reg.shutdown()
        return out

    out = asyncio.run(main())
    engine.dispose()
    return out


def _check_failed(url: str, out: dict[str, Any], expect: str) -> LiveSession:
    bad: LiveSession = out["bad"]
    code, message = out["closed"]
    assert code is ErrorCode.LEARNER_FAILED
    assert expect in message and expect in (bad.error or "")
    assert out["good_state"] is SessionState.RUNNING and out["good_frames"] > 5
    # every tick that ran before the failure is stored once, flushed by the failure itself
    assert out["written_before_shutdown"] >= bad.ticks > 0
    assert _ticks(url, bad.db_id) == list(range(bad.ticks))
    engine = create_engine(url)
    with Session(engine) as db:
        assert db.get(PlaySession, bad.db_id).state is SessionState.ENDED
    engine.dispose()
    return bad


@pytest.mark.parametrize(
    ("explode_after", "inline"),
    [(2, False), (40, True)],
    ids=["thread-pool", "inline"],
)
def test_a_learner_exception_ends_only_its_session_with_its_last_state_saved(
    sqlite_url: str, test_kinds: None, explode_after: int, inline: bool
):
    # The first ticks run in the pool (the work estimate starts high), later ones inline.
    out = _failing_session(sqlite_url, _spec("test_exploding", explode_after=explode_after))
    assert out["inline"] is inline
    bad = _check_failed(sqlite_url, out, f"learner exploded at update {explode_after + 1}")
    (policy,) = _policies(sqlite_url, bad.db_id)
    assert f"saved as policy {policy.id}" in out["closed"][1]
    assert policy.meta["saved_by"] == "failed" and "exploded" in policy.meta["error"]
    # the last good state: every update before the failing one, nothing of that one
    learner = learner_from_bytes(policy.snapshot)
    assert learner.kind == "test_exploding" and learner.n_seen_ == explode_after
    assert policy.points_seen == explode_after


def test_an_update_the_worker_process_rejects_ends_the_session(
    sqlite_url: str, test_kinds: None, monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.setattr(learner_process, "START_METHOD", "fork")  # the child knows the kind
    out = _failing_session(
        sqlite_url, _spec("test_exploding", explode_after=10), process_kinds=("test_exploding",)
    )
    bad = _check_failed(sqlite_url, out, "learner update failed: RuntimeError")
    (policy,) = _policies(sqlite_url, bad.db_id)
    assert f"saved as policy {policy.id}" in out["closed"][1]
    assert learner_from_bytes(policy.snapshot).n_seen_ == policy.points_seen == 10
    assert not bad.loop.learner.alive  # the worker was stopped after the snapshot


def test_a_killed_worker_process_ends_the_session_and_says_its_state_is_lost(sqlite_url: str):
    out = _failing_session(
        sqlite_url, _spec("roger", particles=2), process_kinds=("roger",), kill_worker=True
    )
    bad = _check_failed(sqlite_url, out, "exit code -9")
    assert "its state is lost, no policy was saved" in out["closed"][1]
    assert _policies(sqlite_url, bad.db_id) == []


def test_drain_saves_every_learner_as_a_policy_and_tells_the_clients(
    sqlite_url: str, test_kinds: None
):
    engine = make_engine(sqlite_url)
    # a batch far larger than the run: nothing is flushed before the drain
    writer = SampleWriter(engine, batch_size=100_000, flush_interval=3600)

    async def main() -> tuple[dict, list[LiveSession], list[Client]]:
        reg = SessionRegistry(engine, writer, process_kinds=("roger",), drain_seconds=20)
        await reg.start()
        sogp = await reg.create(SessionSpec(platform="virtual", task=None, seed=1), None)
        roger = await reg.create(_spec("roger", particles=2), None)
        demo = asyncio.ensure_future(_demonstrate(roger))
        idle = await reg.create(SessionSpec(platform="virtual", task=None), None)  # no join
        clients = [Client(), Client()]
        await sogp.attach(clients[0])
        await roger.attach(clients[1])
        for k in range(10):
            await waits.ticks(sogp, k + 1)
            sogp.submit_action(Action(frame=sogp.newest_frame, action=[0.25]))
        await waits.tick_until(roger, lambda: roger.loop.updates >= 10)
        await waits.tick_until(sogp, lambda: sogp.loop.updates >= 5)
        assert writer.written == 0
        drain = asyncio.ensure_future(reg.drain())
        # Kept: not a wait for time but one turn of the event loop, in which the drain task
        # begins; from that first instant the registry refuses.
        await asyncio.sleep(0)
        assert reg.closing
        with pytest.raises(RuntimeError, match="shutting down"):
            await reg.create(SessionSpec(platform="virtual", task=None), None)
        report = await drain
        await demo
        assert await reg.drain() == report  # idempotent
        await reg.shutdown()
        return report, [sogp, roger, idle], clients

    report, sessions, clients = asyncio.run(main())
    engine.dispose()
    assert report["sessions"] == 3 and report["policies_saved"] == 3
    assert report["not_saved"] == {} and report["not_ended"] == []
    assert report["rows_flushed"] == sum(s.ticks for s in sessions)
    for s in sessions:
        assert s.state is SessionState.ENDED
        assert _ticks(sqlite_url, s.db_id) == list(range(s.ticks))
        (policy,) = _policies(sqlite_url, s.db_id)
        assert policy.meta["saved_by"] == "shutdown" and policy.id == s.saved_policy_id
        learner = learner_from_bytes(policy.snapshot)
        assert learner.kind == s.spec.learner_kind
        assert learner.n_seen_ == policy.points_seen == s.loop.updates
    assert sessions[1].loop.updates >= 10 and not sessions[1].loop.learner.alive
    for c, s in zip(clients, sessions, strict=False):
        code, message = c.closed
        assert code is ErrorCode.SERVER_SHUTTING_DOWN
        assert message.endswith(f"saved as policy {s.saved_policy_id}")


def test_drain_gives_up_a_snapshot_that_never_comes(sqlite_url: str, test_kinds: None):
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)

    async def main() -> tuple[dict, LiveSession, Client]:
        reg = SessionRegistry(engine, writer, drain_seconds=0.4)
        await reg.start()
        stuck = await reg.create(_spec("test_stuck"), None)
        c = Client()
        await stuck.attach(c)
        demo = asyncio.ensure_future(_demonstrate(stuck))
        await waits.ticks(stuck, 5)
        report = await reg.drain()
        await demo
        SAVE_GATE.set()  # lets the abandoned snapshot thread finish
        await reg.shutdown()
        return report, stuck, c

    report, stuck, c = asyncio.run(main())
    engine.dispose()
    assert report["policies_saved"] == 0 and report["not_ended"] == []
    assert report["not_saved"] == {stuck.public_id: "TimeoutError"}
    assert c.closed == (
        ErrorCode.SERVER_SHUTTING_DOWN,
        "the server is shutting down; the session has ended; "
        "the learner could not be saved (TimeoutError)",
    )
    assert _ticks(sqlite_url, stuck.db_id) == list(range(stuck.ticks))
    assert _policies(sqlite_url, stuck.db_id) == []


def test_over_the_wire_failure_and_drain_messages(sqlite_url: str, test_kinds: None):
    client = open_client(sqlite_url)
    try:
        tok, h = guest(client)
        bad = new_session(client, h, learner_kind="test_exploding", learner_params={})
        with client.websocket_connect(f"/ws/sessions/{bad}") as ws:
            ws.send_text(hello(tok))
            for _ in range(300):  # six demonstrated ticks are enough to explode
                m = recv_until(ws, lambda m: m.type in ("frame", "error"))
                if m.type == "error":
                    break
                ws.send_text(f'{{"type": "action", "frame": {m.frame}, "action": [0.5]}}')
            assert m.type == "error" and m.code.value == "learner_failed" and m.fatal
            assert "learner exploded" in m.message and "saved as policy" in m.message
        live = new_session(client, h)
        with client.websocket_connect(f"/ws/sessions/{live}") as ws:
            ws.send_text(hello(tok))
            recv_until(ws, lambda m: m.type == "frame")
            report = client.portal.call(client.app.state.registry.drain)
            err = recv_until(ws, is_error("server_shutting_down"))
            assert report["policies_saved"] == 1
            assert err.fatal and "saved as policy" in err.message
        # during (and after) the drain: no new session, no join
        r = client.post("/api/sessions", json={"platform": "virtual"}, headers=h)
        assert r.status_code == 503 and "shutting down" in r.json()["detail"]
        with client.websocket_connect(f"/ws/sessions/{live}") as ws:
            ws.send_text(hello(tok))
            assert recv_until(ws, lambda m: True, limit=1).code.value == "server_shutting_down"
    finally:
        client.__exit__(None, None, None)


def test_a_worker_outlives_the_servers_signals_and_still_stops():
    remote = learner_process.ProcessLearner(learner_registry.learner_class("sogp")(1, 1))
    try:
        # at once: the child may still be starting (blocked signals wait, then are dropped)
        for sig in (signal.SIGTERM, signal.SIGINT):  # what a group-wide signal delivers
            os.kill(remote.pid, sig)
        remote.update(np.array([0.5]), np.array([0.25]))
        os.kill(remote.pid, signal.SIGTERM)  # and once it is serving
        y, _ = remote.predict(np.array([0.5]))  # answered after both signals
        assert remote.alive and np.isfinite(y).all()
        assert learner_from_bytes(remote.snapshot()).n_seen_ == 1
    finally:
        remote.close()
    assert not remote.alive and remote.exitcode == 0  # stopped by "stop", not by a signal


class _Registry:
    """Stands in for the registry: a drain that lasts until released."""

    def __init__(self) -> None:
        self.drains = 0
        self.started = asyncio.Event()
        self.release = asyncio.Event()

    async def drain(self) -> dict:
        self.drains += 1
        self.started.set()
        await self.release.wait()
        return {}


def test_the_signal_handler_drains_first_and_then_hands_the_signal_on():
    from backend.main import DrainOnSignal

    handed_on: list[int] = []
    previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    for s in previous:  # the server's own handler (uvicorn's), recording what reaches it
        signal.signal(s, lambda sig, frame: handed_on.append(sig))

    async def main() -> list[list[int]]:
        reg = _Registry()
        handler = DrainOnSignal(reg)  # type: ignore[arg-type]
        assert handler.install()
        seen = []
        try:
            signal.raise_signal(signal.SIGTERM)
            signal.raise_signal(signal.SIGTERM)  # `timeout` signals the process, then its group
            await asyncio.wait_for(reg.started.wait(), 10)
            seen.append([reg.drains, *handed_on])  # draining; nothing handed on yet
            reg.release.set()
            assert handler._task is not None
            await asyncio.wait_for(handler._task, 10)  # the drain, then the hand-on
            seen.append([reg.drains, *handed_on])  # drained, then handed on once
            signal.raise_signal(signal.SIGINT)  # Ctrl-C again: at once
            seen.append([reg.drains, *handed_on])
        finally:
            handler.uninstall()
        return seen

    try:
        seen = asyncio.run(main())
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    assert seen == [[1], [1, signal.SIGTERM], [1, signal.SIGTERM, signal.SIGINT]]
