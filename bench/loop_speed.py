"""Headless speed of the Dogged Learning loop on the AIBO soccer platform.

Run ``python -m bench.loop_speed [--ticks N] [--json]``. Three runs of ``N`` ticks each
from the same seed:

* ``baseline`` — the platform and the UGS hand-coded controller alone (``act`` + ``step``),
  no loop: what the simulation itself costs;
* ``teaching`` — ``DoggedLoop`` with SOGP (thesis settings, β = 300) taught by UGS every
  tick (predict + arbitrate + update + step);
* ``autonomy`` — the same learner afterwards in control (predict + step, no update).

It prints ticks per second, the real-time factor (ticks/s ÷ 30 Hz; > 1 means faster than
the robot's own clock) and each loop run's cost relative to the baseline; with ``--json``
one JSON object as the last line::

    {"ticks": N, "baseline_tps": ..., "teaching_tps": ..., "autonomy_tps": ...,
     "teaching_realtime": ..., "autonomy_realtime": ..., "teaching_vs_baseline": ...,
     "autonomy_vs_baseline": ..., "basis_vectors": ...}
"""

from __future__ import annotations

import argparse
import json
import time

from backend.learners.sogp import SOGP
from backend.loop import ControllerDemonstrator, DoggedLoop, NullDemonstrator
from backend.sim.aibo import AiboSoccer
from backend.sim.controllers import make_controller
from backend.sim.platform import TICK_HZ


def _baseline(ticks: int, seed: int) -> float:
    platform, hcc = AiboSoccer(), make_controller("ugs")
    s = platform.reset(seed=seed)
    t0 = time.perf_counter()
    for _ in range(ticks):
        s = platform.step(hcc.act(s))
    return ticks / (time.perf_counter() - t0)


def measure(ticks: int, seed: int = 0) -> dict[str, float]:
    base = _baseline(ticks, seed)
    platform = AiboSoccer()
    learner = SOGP(len(platform.perception_space), len(platform.actuation_space))
    loop = DoggedLoop(platform, learner, ControllerDemonstrator(make_controller("ugs")))
    loop.reset(seed=seed)
    t0 = time.perf_counter()
    loop.run(ticks)
    teach = ticks / (time.perf_counter() - t0)
    loop.demonstrator = NullDemonstrator()
    loop.reset(seed=seed)
    t0 = time.perf_counter()
    loop.run(ticks)
    auto = ticks / (time.perf_counter() - t0)
    return {
        "ticks": ticks,
        "baseline_tps": base,
        "teaching_tps": teach,
        "autonomy_tps": auto,
        "teaching_realtime": teach / TICK_HZ,
        "autonomy_realtime": auto / TICK_HZ,
        "teaching_vs_baseline": teach / base,
        "autonomy_vs_baseline": auto / base,
        "basis_vectors": learner.size,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.loop_speed", description=__doc__)
    parser.add_argument("--ticks", type=int, default=900, help="ticks per run (900 = 30 s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    r = measure(args.ticks, args.seed)
    print(f"{'run':<10} {'ticks/s':>10} {'x real time':>12} {'vs baseline':>12}")
    print(
        f"{'baseline':<10} {r['baseline_tps']:>10.0f} {r['baseline_tps'] / TICK_HZ:>12.1f} "
        f"{1.0:>12.2f}"
    )
    for k in ("teaching", "autonomy"):
        print(
            f"{k:<10} {r[k + '_tps']:>10.0f} {r[k + '_realtime']:>12.1f} "
            f"{r[k + '_vs_baseline']:>12.2f}"
        )
    print(f"SOGP basis vectors after teaching: {r['basis_vectors']}")
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
