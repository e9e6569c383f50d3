"""Ticks per second of the headless AIBO platform driven by a controller, on one core.

Times are process CPU time (``time.process_time``: the cost on one core, not inflated when
other processes share the machine); the wall-clock rate of the full loop is reported too.
Measured in one run: the full loop (controller + ``AiboSoccer.step``: gait, motors, trap,
pymunk, referee, perception), the pymunk step alone on the same world (the baseline the
platform's overhead is a ratio of), ``World.step`` (pymunk plus the per-tick cache reset
that makes snapshots exact) and one perception computation. Target: >= 3000 ticks/s.

Usage: ``python -m bench.sim_speed [--ticks N] [--json]``; with ``--json`` the last line is
``{"ticks_per_s": ..., "pymunk_only_ticks_per_s": ..., "perception_us": ..., ...}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import numpy as np

from backend.sim.aibo import AiboSoccer
from backend.sim.aibo_spaces import blob_slice
from backend.sim.field import Start

STARTS = [
    Start(robot_x=-1.0, robot_y=0.0, robot_heading=0.0, ball_x=0.0, ball_y=0.3),
    Start(robot_x=0.5, robot_y=1.0, robot_heading=-1.0, ball_x=1.5, ball_y=-0.5),
    Start(robot_x=-2.0, robot_y=-1.2, robot_heading=math.pi / 2, ball_x=-0.5, ball_y=1.0),
    Start(robot_x=1.5, robot_y=-1.0, robot_heading=math.pi, ball_x=2.2, ball_y=0.8),
]


def scripted_policy(s: np.ndarray) -> np.ndarray:
    """A small perception-based ball chaser (used when no hand-coded controller exists)."""
    bx, by, bs = s[blob_slice("orange")]
    neck, pan = s[18], s[19]
    a = np.zeros(10)
    if bs > 0:
        a[4] = pan - 0.5 * bx  # head tracks the ball
        a[3] = neck + 0.4 * by
        a[2] = 2.0 * (pan - 0.5 * bx)
        a[0] = 0.3 if neck > -0.9 else 0.05
        a[9] = 1.0 if (neck < -1.0 and abs(pan) < 0.2) else 0.0
    else:
        a[2] = 1.2
        a[3] = -0.6
        a[4] = 0.6 * math.sin(0.1 * float(s[22] + s[23]))
    a[3:9] = np.clip(a[3:9], [-1.3, -1.57, -0.26, -0.96, 0, -1.05], [0, 1.57, 0.78, 0, 1.05, 1.05])
    return a


def _controller() -> tuple[str, Callable[[np.ndarray], np.ndarray]]:
    try:
        from backend.sim.controllers.ugs import UnimapGoalScorer
    except ImportError:
        return "scripted ball chaser", scripted_policy
    ctrl = UnimapGoalScorer()
    return "unimap goal scorer (UGS)", ctrl.act


def bench_platform(ticks: int) -> dict[str, float]:
    name, policy = _controller()
    p = AiboSoccer()
    per_episode = 900
    done = 0
    ctrl_time = 0.0
    goals = 0
    clock = time.process_time
    w0 = time.perf_counter()
    t0 = clock()
    while done < ticks:
        s = p.reset(seed=done, start=STARTS[(done // per_episode) % len(STARTS)])
        for _ in range(min(per_episode, ticks - done)):
            c0 = clock()
            a = policy(s)
            ctrl_time += clock() - c0
            s = p.step(a)
            done += 1
            goals += "goal" in p.info()["events"]
    total = clock() - t0
    wall = time.perf_counter() - w0
    return {
        "controller": name,
        "ticks_per_s": ticks / total,
        "wall_ticks_per_s": ticks / wall,
        "tick_us": 1e6 * total / ticks,
        "controller_us": 1e6 * ctrl_time / ticks,
        "goals": goals,
    }


def bench_pymunk(ticks: int) -> dict[str, float]:
    p = AiboSoccer()
    p.reset(seed=0, start=STARTS[0])
    w = p.world
    w.robots[0].command = (0.2, 0.0, 0.5)
    w.begin_tick()
    h = w.dt / w.substeps
    space = w.space
    clock = time.process_time
    t0 = clock()
    for _ in range(ticks):
        for _ in range(w.substeps):
            space.step(h)
    raw = clock() - t0
    t0 = clock()
    for _ in range(ticks):
        w.step()
    world = clock() - t0
    return {
        "pymunk_only_ticks_per_s": ticks / raw,
        "pymunk_us": 1e6 * raw / ticks,
        "world_step_us": 1e6 * world / ticks,
    }


def bench_perception(n: int) -> float:
    p = AiboSoccer()
    p.reset(seed=0, start=STARTS[0])
    occ: list = []
    rng, cfg = p.np_random, p.config
    t0 = time.process_time()
    for _ in range(n):
        p.robot.perceive(occ, rng, cfg)
    return 1e6 * (time.process_time() - t0) / n


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=9000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    plat = bench_platform(args.ticks)
    pm = bench_pymunk(args.ticks)
    perc = bench_perception(max(2000, args.ticks // 2))
    res = {
        "ticks_per_s": round(plat["ticks_per_s"], 1),
        "pymunk_only_ticks_per_s": round(pm["pymunk_only_ticks_per_s"], 1),
        "perception_us": round(perc, 2),
        "wall_ticks_per_s": round(plat["wall_ticks_per_s"], 1),
        "tick_us": round(plat["tick_us"], 2),
        "controller_us": round(plat["controller_us"], 2),
        "pymunk_us": round(pm["pymunk_us"], 2),
        "world_step_us": round(pm["world_step_us"], 2),
        "platform_over_pymunk": round(plat["tick_us"] / pm["pymunk_us"], 2),
        "target_ticks_per_s": 3000,
        "meets_target": plat["ticks_per_s"] >= 3000,
        "ticks": args.ticks,
        "controller": plat["controller"],
        "goals": plat["goals"],
    }
    print(f"controller:            {res['controller']}")
    print(
        f"platform + controller: {res['ticks_per_s']:10.1f} ticks/s ({res['tick_us']:.1f} µs/tick,"
        f" of which controller {res['controller_us']:.1f} µs)"
    )
    print(f"  wall clock:          {res['wall_ticks_per_s']:10.1f} ticks/s")
    pm_rate, pm_us = res["pymunk_only_ticks_per_s"], res["pymunk_us"]
    print(f"pymunk step alone:     {pm_rate:10.1f} ticks/s ({pm_us:.1f} µs)")
    print(f"World.step:            {res['world_step_us']:10.1f} µs/tick")
    print(f"one perception:        {res['perception_us']:10.1f} µs")
    ratio, met = res["platform_over_pymunk"], res["meets_target"]
    print(f"full tick / pymunk:    {ratio:10.2f} x;  target 3000 ticks/s met: {met}")
    if args.json:
        print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
