"""Per-trial field-test outcomes of the hand-coded controllers, for the simulator's
same-behaviour regression test (tests/test_sim_outcomes.py).

``python -m tests.field_outcomes --write`` runs the UGS and MGS scoring field tests and the
goalie field test (13 locations × 1 trial, seed 0, the full 4500-tick trials) and writes each
trial's outcome, length and a SHA-256 digest of every perception it saw to
``tests/data/field_outcomes.json``. The committed file was computed with the simulator as it
was before its speed work (commit 74faa90); a faster simulator must reproduce it.

The outcomes are what the test pins. The digests are exact bits, which depend on the machine
and its numpy and BLAS builds (numpy picks SIMD code for ``exp`` and the BLAS its kernels by
CPU), so they are compared on one machine: ``git checkout 74faa90 -- backend``, ``python -m
tests.field_outcomes > ref.json``, ``git checkout HEAD -- backend``, then ``python -m
tests.field_outcomes --check ref.json`` reports every trial as bit-identical or not.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from backend.sim import field_test as ft
from backend.sim.controllers import make_controller

PATH = Path(__file__).parent / "data" / "field_outcomes.json"
RUNS = (("ugs", "score"), ("mgs", "score"), ("goalie", "goalie"))
SEED = 0


def run(controller: str, task: str, locations: list[int] | None = None) -> list[dict[str, Any]]:
    """Each trial's location, seed, success, outcome, ticks and perception digest."""
    digests: dict[int, Any] = {}
    current: list[Any] = [None]

    def rec(p: np.ndarray, a: np.ndarray, policy: Any) -> None:
        h = current[0]
        h.update(np.ascontiguousarray(p, dtype=float).tobytes())

    trials = []
    for loc in ft.choose_locations(locations):
        current[0] = hashlib.sha256()
        res = ft.run_field_test(
            lambda: make_controller(controller), task, 1, SEED, locations=[loc.index], recorder=rec
        )
        (t,) = res.trials
        digests[loc.index] = current[0].hexdigest()
        trials.append(
            {
                "location": t.location,
                "seed": t.seed,
                "success": t.success,
                "outcome": t.outcome,
                "ticks": t.ticks,
                "perception_sha256": digests[loc.index],
            }
        )
    return trials


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {PATH}")
    ap.add_argument(
        "--check",
        nargs="?",
        const=PATH,
        type=Path,
        metavar="FILE",
        help=f"compare with FILE (default {PATH}), digests included",
    )
    args = ap.parse_args(argv)
    out: dict[str, Any] = {"seed": SEED, "trials_per_location": 1, "runs": {}}
    for controller, task in RUNS:
        t0 = time.process_time()
        out["runs"][controller] = {"task": task, "trials": run(controller, task)}
        wins = sum(t["success"] for t in out["runs"][controller]["trials"])
        print(f"{controller}: {wins}/13 in {time.process_time() - t0:.1f} s CPU", file=sys.stderr)
    text = json.dumps(out, indent=1) + "\n"
    if args.check:
        want = json.loads(args.check.read_text())["runs"]
        for controller, run_ in out["runs"].items():
            for got, exp in zip(run_["trials"], want[controller]["trials"], strict=True):
                same = got == exp
                outcome = all(got[k] == exp[k] for k in ("success", "outcome", "ticks"))
                print(
                    f"{controller} location {got['location']:2d}: "
                    + ("bit-identical" if same else "same outcome" if outcome else "DIFFERENT")
                )
    elif args.write:
        PATH.write_text(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
