"""The temporal ROGER on the multimap scorer trained as a live session trains it (issue 20).

``python -m research.live_schedule [--seeds 0 1 2] [--trials 3] [--every 900]
[--schedules online,live,batch] [--json]``

The batch protocol's MGS row updates the learner on the HCC's demonstrations and then runs
its consolidation step once, on everything (``research.train_batch.train_on``). A live
session's learner never sees "everything": its worker consolidates in the background after
every ``every`` taught pairs and when the teacher lets go
(:mod:`backend.sessions.consolidation`). This trains the study's ``roger_temporal`` on the
same demonstrations (seed ``s + 1000``, the same thinning, in their order) under three
schedules and field-tests each on seed ``s``:

* ``online``: updates only (a learner with no consolidation step: what a live session
  learned before it had one);
* ``live``: the live worker's schedule
  (:class:`~research.consolidation_schedule.Consolidation`): a
  consolidation after every ``every`` pairs, and one when the teacher lets go after the
  last demonstration;
* ``batch``: the batch protocol's one consolidation at the end.

The background job's replay leaves the learner an in-line consolidation leaves, so
consolidating in line here measures what the session would play with.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from typing import Any

from research.consolidation_schedule import (
    CONSOLIDATE_EVERY,
    CONSOLIDATE_IDLE_TICKS,
    Consolidation,
)
from research.evaluate_policy import field_test_policy
from research.train_batch import (
    DEMO_SEED_OFFSET,
    make_learner,
    record_demonstrations,
    training_indices,
)

SCHEDULES = ("online", "live", "batch")
TASK = "mgs"
KIND = "roger_temporal"


def train_scheduled(seed: int, schedule: str, every: int = CONSOLIDATE_EVERY) -> dict[str, Any]:
    """Train on seed ``seed``'s demonstrations under ``schedule``; the learner and facts."""
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; known: {list(SCHEDULES)}")
    demos = record_demonstrations(TASK, seed + DEMO_SEED_OFFSET)
    X, Y = demos.unit()
    idx = training_indices(demos, KIND)
    learner = make_learner(TASK, KIND, seed)
    t0 = time.perf_counter()
    plan = Consolidation(learner, every if schedule == "live" else 0, CONSOLIDATE_IDLE_TICKS)
    for i in idx:
        learner.update(X[i], Y[i])
        plan.learned(1)
    plan.finish()  # live: the teacher lets go at the end
    if schedule == "batch":
        plan.reports.append(learner.consolidate())
    return {
        "learner": learner,
        "points": len(idx),
        "consolidations": len(plan.reports),
        "experts": [None if r is None else r["experts_after"] for r in plan.reports],
        "train_seconds": round(time.perf_counter() - t0, 1),
    }


def evaluate(
    seeds: Sequence[int], schedules: Sequence[str], trials: int, every: int
) -> dict[str, Any]:
    out: dict[str, Any] = {"task": TASK, "learner": KIND, "every": every, "trials": trials}
    rows: dict[str, Any] = {}
    for schedule in schedules:
        per_seed = []
        for seed in seeds:
            trained = train_scheduled(seed, schedule, every)
            res = field_test_policy(trained.pop("learner"), TASK, seed, trials=trials)
            wins = [r.successes for r in res.per_location]
            per_seed.append(
                {"seed": seed, "success_rate": round(res.success_rate, 4), "wins": wins, **trained}
            )
            print(
                f"{schedule} seed {seed}: {sum(wins)} of {len(wins) * trials} "
                f"({trained['consolidations']} consolidations, {trained['train_seconds']} s)",
                flush=True,
            )
        mean = sum(r["success_rate"] for r in per_seed) / len(per_seed)
        rows[schedule] = {"success_rate": round(mean, 4), "per_seed": per_seed}
    out["schedules"] = rows
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.live_schedule", description=__doc__)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="evaluation seeds")
    ap.add_argument("--trials", type=int, default=3, help="trials per location (1..10)")
    ap.add_argument("--every", type=int, default=CONSOLIDATE_EVERY, help="pairs (1..100000)")
    ap.add_argument("--schedules", default=",".join(SCHEDULES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    seeds = args.seeds
    if any(not 0 <= s <= 10_000 for s in seeds):
        ap.error("--seeds must be in 0..10000")
    schedules = [s for s in args.schedules.split(",") if s]
    bad = sorted(set(schedules) - set(SCHEDULES)) or (not schedules and ["(none)"])
    if bad:
        ap.error(f"--schedules: unknown {bad}; known: {list(SCHEDULES)}")
    if not 1 <= args.trials <= 10 or not 1 <= args.every <= 100_000:
        ap.error("need 1 <= --trials <= 10 and 1 <= --every <= 100000")
    res = evaluate(seeds, schedules, args.trials, args.every)
    for name, row in res["schedules"].items():
        print(f"{name}: {row['success_rate']:.3f}")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
