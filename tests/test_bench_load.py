"""``bench.load``'s parts: sessions with learning off (the HCC-only kind) never update their
learner, in the loop and through the real server; a load step's figures come from the
server's process tree (a ROGER session's learner process included) and its database; the
bots of a step can run in worker processes (``bench.bot_pool``), which report each
session as it starts and every bot's result at the end."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
from service_client import migrate

from backend.learners.sogp import SOGP
from backend.loop import ControllerDemonstrator, DoggedLoop
from backend.protocol import Source
from backend.sim.aibo import AiboSoccer
from backend.sim.controllers import make_controller
from bench.bot_pool import BotPool
from bench.session_ramp import SampleCounter, run_step, serve


def test_learning_off_never_updates_the_learner() -> None:
    def loop(learning: bool) -> DoggedLoop:
        p = AiboSoccer()
        learner = SOGP(len(p.perception_space), len(p.actuation_space), seed=0)
        demo = ControllerDemonstrator(make_controller("ugs"))
        lp = DoggedLoop(p, learner, demo, learning=learning)
        lp.reset(seed=3, start=0)
        return lp

    on, off = loop(True), loop(False)
    s_on, s_off = on.run(40), off.run(40)
    assert on.updates == 40 and on.learner.introspect()["points_seen"] == 40
    assert off.updates == 0 and off.learner.introspect()["points_seen"] == 0
    assert all(s.learned for s in s_on) and not any(s.learned for s in s_off)
    # The demonstrator still drives: same arbitration and actions as with learning on.
    assert [s.source for s in s_off] == [Source.DEMONSTRATOR] * 40
    np.testing.assert_array_equal(s_on[0].applied_action, s_off[0].applied_action)


def test_a_load_step_measures_the_server_tree_and_the_log(tmp_path: Path) -> None:
    url = migrate(f"sqlite:///{tmp_path / 'load.db'}")
    counter = SampleCounter(url)
    try:
        with serve(tmp_path, url, lifetime_s=120) as server:

            async def steps() -> tuple[dict, dict]:
                short = {"window_s": 2.0, "spread_s": 0.3, "counter": counter}
                hcc = await run_step(
                    server.base, server.pid, "sogp", 2, 5.0, 1, learning=False, **short
                )
                roger = await run_step(server.base, server.pid, "roger", 1, 5.0, 2, **short)
                return hcc, roger

            hcc, roger = asyncio.run(steps())
    finally:
        counter.close()
    for r in (hcc, roger):
        assert r["errors"] == 0 and r["ticks_per_s"] > 0
        assert r["server_cpu_cores"] is not None and r["server_cpu_cores"] > 0
        assert r["server_rss_mb"] > 50 and r["server_pss_mb"] is not None
        assert r["client_frame_to_ack_p50_ms"] is not None
        assert r["samples_committed_per_s"] >= 0
        json.dumps(r)
    assert hcc["sessions"] == 2 and hcc["learning"] is False
    assert hcc["learner_updates"] == 0  # learning off, through the API
    # SOGP sessions live in the server process; its one child is the SQLite writer process
    assert hcc["server_processes"] == 2
    assert roger["learner_updates"] > 0
    assert roger["server_processes"] > hcc["server_processes"]  # + ROGER's worker processes


def test_a_step_with_its_bots_in_worker_processes(tmp_path: Path) -> None:
    url = migrate(f"sqlite:///{tmp_path / 'pool.db'}")
    with serve(tmp_path, url, lifetime_s=120) as server, BotPool(2) as pool:

        async def step() -> dict:
            return await run_step(
                server.base, server.pid, "sogp", 3, 5.0, 4, window_s=2.0, spread_s=0.3, pool=pool
            )

        r = asyncio.run(step())
        again = asyncio.run(step())  # the workers stay up across steps
    for x in (r, again):
        # every session was seen by both probes (the workers told the bench its id and
        # token while it ran) and ticked; the bots' CPU is the workers'
        assert x["errors"] == 0 and x["ticks_per_s"] >= 3 * 25, x
        assert x["bots_cpu_cores"] > 0 and x["rtt_p50_ms"] is not None
        assert 0 <= x["rtt_over_5ms_pct"] <= 100
