"""Headless speed of the Dogged Learning loop on the AIBO soccer platform.

Run ``python -m bench.loop_speed [--ticks N] [--json]``. Three runs of ``N`` ticks each
from the same seed:

* ``baseline`` — the platform and the UGS hand-coded controller alone (``act`` + ``step``),
  no loop: what the simulation itself costs;
* ``teaching`` — ``DoggedLoop`` with SOGP (thesis settings, β = 300) taught by UGS every
  tick (predict + arbitrate + update + step);
* ``autonomy`` — the same learner afterwards in control (predict + step, no update).

Then the memory a teaching tick allocates, under ``tracemalloc`` (not timed): for
``--alloc-ticks`` more ticks of the taught loop, each tick's transient peak above what was
allocated before it (``tick_alloc_peak_kb_*``: the largest and the median) and what the
ticks kept (``tick_retained_bytes``, all of them together, the returned records dropped),
beside the size of one β × β float matrix (``beta_matrix_kb``), the allocation a tick must
never make (house rule: rank-one updates, no per-tick β × β matrices).

It prints ticks per second, the real-time factor (ticks/s ÷ 30 Hz; > 1 means faster than
the robot's own clock) and each loop run's cost relative to the baseline; with ``--json``
one JSON object as the last line::

    {"ticks": N, "baseline_tps": ..., "teaching_tps": ..., "autonomy_tps": ...,
     "teaching_realtime": ..., "autonomy_realtime": ..., "teaching_vs_baseline": ...,
     "autonomy_vs_baseline": ..., "basis_vectors": ..., "tick_alloc_peak_kb_max": ...,
     "tick_alloc_peak_kb_median": ..., "tick_retained_bytes": ..., "beta_matrix_kb": ...}
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import tracemalloc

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


def measure(ticks: int, seed: int = 0, alloc_ticks: int = 300) -> dict[str, float]:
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
    loop.demonstrator = ControllerDemonstrator(make_controller("ugs"))
    alloc = _allocations(loop, alloc_ticks)
    beta = learner.capacity_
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
        **alloc,
        "beta_matrix_kb": round(beta * beta * 8 / 1024, 1),
    }


def _allocations(loop: DoggedLoop, ticks: int) -> dict[str, float]:
    """Each teaching tick's transient allocation peak and what ``ticks`` of them keep."""
    loop.tick()  # caches warm before tracing
    peaks: list[int] = []
    tracemalloc.start()
    try:
        start = tracemalloc.get_traced_memory()[0]
        for _ in range(ticks):
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            loop.tick()  # the record is dropped at once, as the session's recorder copies it
            peaks.append(tracemalloc.get_traced_memory()[1] - base)
        kept = tracemalloc.get_traced_memory()[0] - start
    finally:
        tracemalloc.stop()
    return {
        "alloc_ticks": ticks,
        "tick_alloc_peak_kb_max": round(max(peaks) / 1024, 1),
        "tick_alloc_peak_kb_median": round(statistics.median(peaks) / 1024, 1),
        "tick_retained_bytes": kept,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.loop_speed", description=__doc__)
    parser.add_argument("--ticks", type=int, default=900, help="ticks per run (900 = 30 s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--alloc-ticks", type=int, default=300, help="ticks traced for memory")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    if not 1 <= args.alloc_ticks <= 100_000:
        parser.error("--alloc-ticks must be within [1, 100000]")
    r = measure(args.ticks, args.seed, args.alloc_ticks)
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
    print(
        f"a teaching tick allocates at most {r['tick_alloc_peak_kb_max']} KB at once (median "
        f"{r['tick_alloc_peak_kb_median']} KB; a β × β matrix: {r['beta_matrix_kb']} KB); "
        f"{r['alloc_ticks']} ticks kept {r['tick_retained_bytes']} bytes"
    )
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
