"""Evaluate HCCs and batch-learned policies on the field test (thesis Table 5.1).

For each task and each seed ``s``: the HCC is field-tested under seed ``s``; each learner is
trained by the batch protocol on demonstrations recorded under ``s + 1000`` and field-tested
under ``s`` (fresh placement and sensing noise); its action MSE is measured against a
held-out demonstration set recorded under ``s + 2000`` ([-1, 1]-scaled actions, mean over
the 10 dimensions and the held-out ticks). Rates are reported per seed, as mean and standard
deviation over seeds, and per location as successes over attempts pooled over the seeds.

``python -m backend.study.evaluate_policy [--task ugs mgs goalie] [--learners hcc sogp roger
lwpr] [--seeds 0 1 2] [--trials N] [--locations 1,2,..] [--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.sim.controllers import make_controller
from backend.sim.evaluate import parse_locations
from backend.sim.field_test import TRIAL_TICKS, FieldTestResult, run_field_test
from backend.study.policy import LearnedPolicy
from backend.study.tasks import LEARNERS, TASKS, THESIS_PERCENT, get_task
from backend.study.train_batch import (
    DEMO_SEED_OFFSET,
    HELDOUT_SEED_OFFSET,
    Demonstrations,
    learner_facts,
    record_demonstrations,
    train_on,
)

ROWS: tuple[str, ...] = ("hcc", *LEARNERS)
Log = Callable[[str], None]


def field_test_policy(
    learner: Learner,
    task: str,
    seed: int,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    *,
    max_ticks: int = TRIAL_TICKS,
) -> FieldTestResult:
    """Field-test a trained learner as a policy (fresh adapter per trial)."""
    t = get_task(task)
    return run_field_test(
        lambda: LearnedPolicy(learner),
        t.field_task,
        trials or t.trials_per_location,
        seed,
        locations=locations,
        max_ticks=max_ticks,
        name=learner.kind,
    )


def field_test_hcc(
    task: str,
    seed: int,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    *,
    max_ticks: int = TRIAL_TICKS,
) -> FieldTestResult:
    """Field-test the task's hand-coded controller."""
    t = get_task(task)
    return run_field_test(
        lambda: make_controller(t.controller),
        t.field_task,
        trials or t.trials_per_location,
        seed,
        locations=locations,
        max_ticks=max_ticks,
        name="hcc",
    )


def action_mse(learner: Learner, heldout: Demonstrations) -> float:
    """Mean squared error of the learner's [-1, 1]-scaled actions against the held-out
    demonstrated ones (all 10 dimensions, all held-out ticks)."""
    X, Y = heldout.unit()
    Y_hat, _ = learner.predict_many(X)
    return float(np.mean((np.asarray(Y_hat) - Y) ** 2))


@dataclass
class RowResult:
    """One row (HCC or a learner) of one task over several seeds."""

    row: str
    runs: list[FieldTestResult] = field(default_factory=list)
    mse: list[float] = field(default_factory=list)
    facts: list[dict[str, Any]] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)

    @property
    def rates(self) -> list[float]:
        return [r.success_rate for r in self.runs]

    def pooled(self) -> list[tuple[int, int]]:
        """(successes, attempts) per location, pooled over seeds."""
        locs = [r.location for r in self.runs[0].per_location]
        out = []
        for i, _ in enumerate(locs):
            out.append(
                (
                    sum(r.per_location[i].successes for r in self.runs),
                    sum(r.per_location[i].trials for r in self.runs),
                )
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        rates = np.array(self.rates)
        d: dict[str, Any] = {
            "rates": [round(float(r), 4) for r in rates],
            "mean": round(float(rates.mean()), 4),
            "std": round(float(rates.std(ddof=1)) if len(rates) > 1 else 0.0, 4),
            "per_location": [f"{s}/{n}" for s, n in self.pooled()],
            "seconds": [round(s, 1) for s in self.seconds],
        }
        if self.mse:
            d["mse"] = round(float(np.mean(self.mse)), 5)
            d["mse_per_seed"] = [round(m, 5) for m in self.mse]
        if self.facts:
            d["facts"] = self.facts
            if "experts" in self.facts[0]:
                d["experts"] = [f["experts"] for f in self.facts]
        return d


def evaluate_task(
    task: str,
    rows: Sequence[str] = ROWS,
    seeds: Sequence[int] = (0, 1, 2),
    *,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    max_ticks: int = TRIAL_TICKS,
    log: Log | None = None,
) -> dict[str, RowResult]:
    """All rows of one task over ``seeds`` (see the module docstring for the protocol)."""
    get_task(task)
    unknown = [r for r in rows if r not in ROWS]
    if unknown or not rows:
        raise ValueError(f"unknown rows {unknown}; known: {list(ROWS)}")
    if not seeds:
        raise ValueError("need at least one seed")
    say = log or (lambda _msg: None)
    out = {r: RowResult(r) for r in rows}
    for s in seeds:
        if "hcc" in rows:
            t0 = time.perf_counter()
            res = field_test_hcc(task, s, trials, locations, max_ticks=max_ticks)
            out["hcc"].runs.append(res)
            out["hcc"].seconds.append(time.perf_counter() - t0)
            say(f"{task} seed {s} hcc {res.success_rate:.2f} ({out['hcc'].seconds[-1]:.0f} s)")
        kinds = [r for r in rows if r != "hcc"]
        if not kinds:
            continue
        demos = record_demonstrations(
            task, s + DEMO_SEED_OFFSET, locations=locations, max_ticks=max_ticks
        )
        heldout = record_demonstrations(
            task, s + HELDOUT_SEED_OFFSET, locations=locations, max_ticks=max_ticks
        )
        for kind in kinds:
            t0 = time.perf_counter()
            learner, n, train_s = train_on(demos, kind, s)
            res = field_test_policy(learner, task, s, trials, locations, max_ticks=max_ticks)
            row = out[kind]
            row.runs.append(res)
            row.mse.append(action_mse(learner, heldout))
            facts = learner_facts(learner)
            facts.update(training_points=n, train_seconds=round(train_s, 1))
            row.facts.append(facts)
            row.seconds.append(time.perf_counter() - t0)
            say(
                f"{task} seed {s} {kind} {res.success_rate:.2f} mse {row.mse[-1]:.4f} "
                f"{facts} ({row.seconds[-1]:.0f} s)"
            )
    return out


def table(task: str, results: dict[str, RowResult]) -> str:
    """Thesis Table 5.1 layout for one task: per-location s/n pooled over seeds, then the
    mean % ± the standard deviation over seeds and the thesis' %."""
    any_row = next(iter(results.values()))
    locs = [r.location for r in any_row.runs[0].per_location]
    head = get_task(task).title.upper()
    lines = [
        head,
        "LOCATION".ljust(8) + "".join(f"{i:>7}" for i in locs) + f"{'%':>6}{'±sd':>6}{'thesis':>8}",
    ]
    for name, row in results.items():
        d = row.to_dict()
        thesis = THESIS_PERCENT[task].get(name)
        lines.append(
            name.upper().ljust(8)
            + "".join(f"{s}/{n}".rjust(7) for s, n in row.pooled())
            + f"{100 * d['mean']:6.0f}{100 * d['std']:6.0f}"
            + (f"{thesis:>8}" if thesis is not None else f"{'–':>8}")
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    prog = "python -m backend.study.evaluate_policy"
    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("--task", nargs="+", default=list(TASKS), choices=sorted(TASKS))
    ap.add_argument("--learners", nargs="+", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--trials", type=int, default=None, help="per location (default 3; goalie 5)")
    ap.add_argument(
        "--locations", type=parse_locations, default=None, help="e.g. 1,2,5 (default all)"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        ap.error("--trials must be >= 1")
    summary: dict[str, Any] = {}
    t0 = time.perf_counter()
    for task in args.task:
        try:
            res = evaluate_task(
                task,
                args.learners,
                args.seeds,
                trials=args.trials,
                locations=args.locations,
                log=lambda m: print(m, file=sys.stderr, flush=True),
            )
        except ValueError as exc:
            ap.error(str(exc))
        print(table(task, res), flush=True)
        summary[task] = {name: row.to_dict() for name, row in res.items()}
    summary["wall_seconds"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
