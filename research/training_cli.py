"""The command line the training protocols share: which task, learner, seed and locations,
and what to do with the trained learner afterwards (save it, field-test it, print JSON)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from backend.learners.base import Learner
from backend.sim.evaluate import parse_locations
from research.tasks import LEARNERS, TASKS


def training_parser(prog: str, description: str | None) -> argparse.ArgumentParser:
    """A parser with ``--task``, ``--learner``, ``--seed`` and ``--locations``; a protocol adds
    its own options, then :func:`add_output_args`."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--task", required=True, choices=sorted(TASKS))
    ap.add_argument("--learner", required=True, choices=list(LEARNERS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--locations", type=parse_locations, default=None, help="e.g. 1,2,5 (default all)"
    )
    return ap


def add_output_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--save", default=None, help="write the trained learner to this .npz")
    ap.add_argument("--evaluate", action="store_true", help="then run the field test")
    ap.add_argument("--trials", type=int, default=None, help="trials per location (evaluate)")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")


def finish(args: argparse.Namespace, learner: Learner, out: dict[str, Any]) -> int:
    """Save and field-test the trained ``learner`` as ``args`` ask, adding to the summary
    ``out``; with ``--json`` print it as the last line. Returns the exit code."""
    if args.save:
        learner.save(args.save)
        out["saved"] = args.save
    if args.evaluate:
        from research.evaluate_policy import field_test_policy

        ft = field_test_policy(learner, args.task, args.seed, args.trials, args.locations)
        print(ft.table())
        out["success_rate"] = ft.success_rate
        out["per_location"] = [r.successes for r in ft.per_location]
    if args.json:
        print(json.dumps(out))
    return 0
