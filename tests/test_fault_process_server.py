"""Process-side faults against a real uvicorn server (free loopback port, bounded lifetime),
counted with :func:`bench.faults_process.audit` (acknowledged actions vs stored ticks):

- a client whose TCP connection is dropped without a close frame and that reconnects within
  the grace period carries on in the same session (frames continue, ticks stored once and
  contiguous); one that never comes back has its session paused after the grace period and
  ended after the idle period, its learner saved; every acknowledged action is stored;
- SIGTERM to the server's process group (as ``timeout``, Ctrl-C or systemd send it) drains:
  each client, ROGER's included, gets ``server_shutting_down`` naming the policy its
  learner was saved as, the ROGER worker outlives the signal long enough to be
  snapshotted, and every acknowledged action is stored.
"""

from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path

import waits
from service_client import migrate

from backend.bots import rest
from backend.local_server import local_server
from bench.faults_process import (
    FaultClient,
    audit,
    drain_report,
    live_status,
    server_env,
    wait_state,
)

SERVER_LIFETIME_S = 120  # the server stops by itself even if the test is killed


def _no_loss(a: dict) -> None:
    # (how many acks were applied rather than superseded depends on the machine's load)
    assert a["acked"] > 0 and a["found"] > 0 and a["missing"] == 0, a
    assert a["gaps"] == 0 and a["duplicates"] == 0 and a["frames_uncovered"] == 0, a


async def _play_until(c: FaultClient, acks: int, frames: int = 0, limit: float = 30) -> None:
    """Play until ``acks`` more actions are acknowledged and ``frames`` more frames came on
    this connection (bounded: a loaded machine ticks slowly, a ROGER worker starts slowly)."""
    want_acks, want_frames = len(c.acks) + acks, c.conns[-1].frames + frames
    end = time.monotonic() + limit
    while (len(c.acks) < want_acks or c.conns[-1].frames < want_frames) and (
        time.monotonic() < end
    ):
        assert await c.play(0.2), "the connection ended"


def test_killed_and_reconnecting_clients_lose_nothing(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'kill.db'}")
    env = server_env(reconnect_grace_seconds=1.5, idle_end_seconds=1.0)

    async def main(base: str) -> tuple[FaultClient, FaultClient, dict]:
        back, gone = FaultClient(base, seed=1), FaultClient(base, seed=2)
        for c in (back, gone):
            await c.create()
            await c.connect()
        await asyncio.gather(_play_until(back, 20, 21), _play_until(gone, 20, 21))
        back.abort()
        gone.abort()  # never returns

        async def watch_gone() -> dict:
            return {"ended": await wait_state(base, gone, "ended", 20)}

        # watched from the drop on. The idle end (1 s without a client) comes before the
        # grace period's pause (1.5 s) or just after it, depending on when the idle check
        # runs, so only the end is asserted, not a pause in between.
        watcher = asyncio.ensure_future(watch_gone())

        last_seen = back.conns[-1].last_frame

        async def dropped() -> bool:
            status = await live_status(base, back)
            return status is not None and status["clients"] == 0 and status["tick"] > last_seen

        # back reconnects once the server has seen it drop and ticked on without it, well
        # inside the grace period
        await waits.until(dropped, 1.0, "the server saw the drop and ticked on")
        welcome = await back.connect()
        first_after = welcome.frame
        await _play_until(back, 20, 21)

        while not watcher.done():  # the other client plays on meanwhile
            await back.play(0.2)
        states = watcher.result()
        await back.close()
        await rest(f"{base}/api/sessions/{back.session_id}/end", "POST", {}, back.token)
        return back, gone, {"first_after": first_after, **states}

    with local_server(url, tmp_path / "server.log", env=env, lifetime_s=SERVER_LIFETIME_S) as s:
        back, gone, seen = asyncio.run(main(s.base))

    # the same session carried on: frames continue past the dropped connection's last one
    assert [c.frames > 20 for c in back.conns] == [True, True]
    assert seen["first_after"] > back.conns[0].last_frame
    assert min(f for f in back.frame_ids[back.conns[0].frames :]) >= seen["first_after"]
    a = audit(url, back)
    _no_loss(a)
    assert a["connections"] == 2 and a["state"] == "ended" and a["policies"] == []
    # the abandoned one: ended by the idle check, its rows all there
    assert seen["ended"] is not None
    g = audit(url, gone)
    _no_loss(g)
    assert g["state"] == "ended"
    assert [p["saved_by"] for p in g["policies"]] == ["idle"]


def test_sigterm_drains_roger_and_sogp_sessions(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'sigterm.db'}")
    env = server_env(shutdown_drain_seconds=20)

    async def main(base: str, pid: int) -> tuple[list[FaultClient], list[bool], bool]:
        clients = [
            FaultClient(base, learner="roger", learner_params={"particles": 3}, seed=3),
            FaultClient(base, learner="sogp", seed=4),
        ]
        for c in clients:
            await c.create()
            await c.connect()
        await asyncio.gather(*(_play_until(c, 15) for c in clients))
        players = [asyncio.ensure_future(c.play_until_closed(40)) for c in clients]
        os.kill(pid, signal.SIGTERM)  # `timeout` hands it to its whole process group
        closed = await asyncio.gather(*players)
        return clients, closed, await waits.process_exit(pid, 40)

    log = tmp_path / "server.log"
    with local_server(url, log, env=env, lifetime_s=SERVER_LIFETIME_S) as s:
        clients, closed, gone = asyncio.run(main(s.base, s.pid))

    assert closed == [True, True] and gone
    report = drain_report(log)
    assert report is not None and report["sessions"] == 2, log.read_text()
    assert report["policies_saved"] == 2 and report["not_saved"] == {}
    for c, kind in zip(clients, ("roger", "sogp"), strict=True):
        (err,) = [e for e in c.errors if e.fatal]
        assert err.code.value == "server_shutting_down"
        a = audit(url, c)
        _no_loss(a)
        assert a["state"] == "ended"
        (policy,) = a["policies"]
        assert policy["kind"] == kind and policy["saved_by"] == "shutdown"
        assert policy["points_seen"] > 0
        assert err.message.endswith(f"saved as policy {policy['id']}")
