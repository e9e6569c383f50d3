"""Ticks per second of the headless AIBO platform driven by a controller, on one core.

Times are process CPU time (``time.process_time``: the cost on one core, not inflated when
other processes share the machine); the wall-clock rate of the full loop is reported too,
and the load average (as ``uptime`` prints it) before and after the run.

Measured in one run:

* the full loop (UGS controller ``act`` + ``AiboSoccer.step``: gait, motors, trap, pymunk,
  referee, perception), noise-free, 4 starts × 900 ticks — the target, >= 20000 ticks/s;
* the same loop with the field test's noise (``FIELD_TEST_CONFIG``: placement, perception,
  miss, motor, walk and kick noise, i.e. the random draws the field test makes);
* the controller alone (the loop's perceptions replayed through a fresh controller, so the
  loop itself carries no per-tick timer calls), one perception, ``World.step``, and the bare
  pymunk step of the same world (the floor any platform overhead is a ratio of);
* the baseline: the same measurements of the simulator as it was before its speed work
  (``--baseline 74faa90``: that commit's ``backend/`` from git, run in a subprocess by this
  very file), so that before and after share the machine's load. ``--baseline none`` skips
  it (e.g. outside a git checkout).

Usage: ``python -m bench.sim_speed [--ticks N] [--baseline REV|none] [--json]``; with
``--json`` the last line is ``{"ticks_per_s": ..., "baseline_ticks_per_s": ...,
"pymunk_only_ticks_per_s": ..., "load_before": [...], ...}``.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.aibo_spaces import blob_slice
from backend.sim.field import Start

TARGET_TICKS_PER_S = 20000
BASELINE_REV = "74faa90"  # the simulator before its speed work (issue 21, target 4)
PER_EPISODE = 900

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


class _Scripted:
    def act(self, s: np.ndarray) -> np.ndarray:
        return scripted_policy(s)

    def reset(self) -> None:
        pass


def _controller() -> tuple[str, Callable[[], Any]]:
    try:
        from backend.sim.controllers.ugs import UnimapGoalScorer
    except ImportError:
        return "scripted ball chaser", _Scripted
    return "unimap goal scorer (UGS)", UnimapGoalScorer


def _field_test_config() -> AiboConfig:
    from backend.sim.field_test import FIELD_TEST_CONFIG

    return FIELD_TEST_CONFIG


def bench_platform(ticks: int, config: AiboConfig | None = None) -> dict[str, Any]:
    """The controller + platform loop over ``ticks`` ticks (episodes of ``PER_EPISODE``)."""
    name, make = _controller()
    ctrl = make()
    p = AiboSoccer(config)
    episodes: list[list[np.ndarray]] = []
    done = goals = 0
    clock = time.process_time
    w0 = time.perf_counter()
    t0 = clock()
    while done < ticks:
        s = p.reset(seed=done, start=STARTS[(done // PER_EPISODE) % len(STARTS)])
        ctrl.reset()
        seen = [s]
        act, step, record = ctrl.act, p.step, seen.append
        for _ in range(min(PER_EPISODE, ticks - done)):
            s = step(act(s))
            record(s)
        done += len(seen) - 1
        goals += p.score
        episodes.append(seen)
    total = clock() - t0
    wall = time.perf_counter() - w0
    # The controller's share: the same perceptions through a fresh controller (UGS is
    # deterministic, so it makes the same decisions).
    ctrl = make()
    t0 = clock()
    for seen in episodes:
        ctrl.reset()
        act = ctrl.act
        for s in seen[:-1]:
            act(s)
    ctrl_time = clock() - t0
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


def measure(ticks: int) -> dict[str, Any]:
    """Every figure of the simulator importable as ``backend`` (no baseline)."""
    plat = bench_platform(ticks)
    noisy = bench_platform(ticks, _field_test_config())
    pm = bench_pymunk(ticks)
    perc = bench_perception(max(2000, ticks // 2))
    return {
        "ticks_per_s": round(plat["ticks_per_s"], 1),
        "field_noise_ticks_per_s": round(noisy["ticks_per_s"], 1),
        "pymunk_only_ticks_per_s": round(pm["pymunk_only_ticks_per_s"], 1),
        "perception_us": round(perc, 2),
        "wall_ticks_per_s": round(plat["wall_ticks_per_s"], 1),
        "tick_us": round(plat["tick_us"], 2),
        "controller_us": round(plat["controller_us"], 2),
        "pymunk_us": round(pm["pymunk_us"], 2),
        "world_step_us": round(pm["world_step_us"], 2),
        "platform_over_pymunk": round(plat["tick_us"] / pm["pymunk_us"], 2),
        "controller": plat["controller"],
        "goals": plat["goals"],
        "field_noise_goals": noisy["goals"],
    }


def measure_baseline(rev: str, ticks: int) -> dict[str, Any]:
    """:func:`measure` of commit ``rev``'s ``backend/``: extracted from git into a temporary
    directory and run there by a copy of this file in a subprocess (same interpreter)."""
    root = Path(__file__).resolve().parents[1]
    archive = subprocess.run(
        ["git", "-C", str(root), "archive", "--format=tar", rev, "backend"],
        capture_output=True,
        check=True,
    ).stdout
    with tempfile.TemporaryDirectory(prefix="sim_speed_baseline_") as tmp:
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(tmp, filter="data")
        (Path(tmp) / "bench").mkdir()
        (Path(tmp) / "bench" / "__init__.py").write_text("")
        shutil.copy(__file__, Path(tmp) / "bench" / "sim_speed.py")
        env = {**os.environ, "PYTHONPATH": tmp}
        cmd = [sys.executable, "-m", "bench.sim_speed", "--ticks", str(ticks)]
        out = subprocess.run(
            [*cmd, "--measure-only"],
            cwd=tmp,
            env=env,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    return json.loads(out.strip().splitlines()[-1])


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=9000)
    ap.add_argument(
        "--baseline",
        default=BASELINE_REV,
        help=f"git revision measured as the baseline (default {BASELINE_REV}), or 'none'",
    )
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--measure-only", action="store_true", help="print measure()'s JSON only (no baseline)"
    )
    args = ap.parse_args(argv)
    load_before = _load()
    res: dict[str, Any] = measure(args.ticks)
    if args.measure_only:
        print(json.dumps(res))
        return res
    base: dict[str, Any] | None = None
    base_error = None
    if args.baseline != "none":
        try:
            base = measure_baseline(args.baseline, args.ticks)
        except (OSError, subprocess.CalledProcessError, ValueError) as e:
            err = getattr(e, "stderr", None)
            base_error = f"{type(e).__name__}: {(err or str(e)).strip()[-300:]}"
    res.update(
        {
            "baseline_rev": None if args.baseline == "none" else args.baseline,
            "baseline_ticks_per_s": None if base is None else base["ticks_per_s"],
            "baseline_field_noise_ticks_per_s": None
            if base is None
            else base.get("field_noise_ticks_per_s"),
            "baseline": base,
            "baseline_error": base_error,
            "speedup": None if base is None else round(res["ticks_per_s"] / base["ticks_per_s"], 2),
            # The same seeds and starts score the same goals as the baseline (with and
            # without noise): a coarse same-behaviour check (tests/test_sim_outcomes.py is
            # the fine one).
            "same_goals_as_baseline": None
            if base is None
            else (res["goals"], res["field_noise_goals"])
            == (base["goals"], base.get("field_noise_goals")),
            "target_ticks_per_s": TARGET_TICKS_PER_S,
            "meets_target": res["ticks_per_s"] >= TARGET_TICKS_PER_S,
            "ticks": args.ticks,
            "load_before": load_before,
            "load_after": _load(),
            "cpus": os.cpu_count(),
        }
    )
    _report(res, base)
    if args.json:
        print(json.dumps(res))
    return res


def _report(res: dict[str, Any], base: dict[str, Any] | None) -> None:
    def row(label: str, key: str, unit: str, fmt: str = "10.1f") -> None:
        now = f"{res[key]:{fmt}} {unit}"
        was = "" if base is None or key not in base else f"   (baseline {base[key]:{fmt}} {unit})"
        print(f"{label:26s}{now}{was}")

    print(f"controller:               {res['controller']}")
    print(
        "load average:             "
        + ", ".join(f"{x:.2f}" for x in res["load_before"])
        + " before, "
        + ", ".join(f"{x:.2f}" for x in res["load_after"])
        + f" after ({res['cpus']} CPUs)"
    )
    row("platform + controller:", "ticks_per_s", "ticks/s")
    row("  per tick:", "tick_us", "µs")
    row("  of which controller:", "controller_us", "µs")
    row("  wall clock:", "wall_ticks_per_s", "ticks/s")
    row("with field-test noise:", "field_noise_ticks_per_s", "ticks/s")
    row("pymunk step alone:", "pymunk_only_ticks_per_s", "ticks/s")
    row("World.step:", "world_step_us", "µs")
    row("one perception:", "perception_us", "µs")
    row("full tick / pymunk:", "platform_over_pymunk", "x", "10.2f")
    if base is None:
        print(f"baseline:                 none ({res['baseline_error'] or 'skipped'})")
    else:
        print(f"speed-up over {res['baseline_rev']}:     {res['speedup']:10.2f} x")
        print(f"same goals as baseline:   {res['same_goals_as_baseline']}")
    print(f"target {res['target_ticks_per_s']} ticks/s per core met: {res['meets_target']}")


if __name__ == "__main__":
    main()
