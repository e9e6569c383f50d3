"""Soccer study benchmark (thesis Table 5.1): HCC, SOGP, ROGER and LWPR on three tasks.

Run ``python -m bench.soccer [--quick] [--seeds 0 1 2] [--task ugs mgs goalie] [--rows ..]
[--rows-out FILE] [--json]``.

For each task (unimap scorer ``ugs``, multimap scorer ``mgs``, ``goalie``) and seed, the HCC
is field-tested and each learner is trained by the batch protocol (one HCC demonstration per
start location, :mod:`research.train_batch`) and field-tested with fresh noise
(:mod:`research.evaluate_policy`); the goalie also gets its Human-Gated row
``sogp_hgc`` (tutelage through the correction gate, the thesis' goalie protocol). The
baseline measured in the same run is the HCC: the benchmark prints each learner's rate and
its ratio learned / HCC. Full mode: 13
locations, 3 trials per location (goalie 5), 3 seeds. ``--quick``: locations 2, 5, 7, 10,
one trial each, one seed, trials capped at 1800 ticks (a minute of play).

With ``--json`` the last line is one JSON object::

    {"ugs": {"hcc": r, "sogp": r, "roger": r, "lwpr": r, "ratios": {...}, "std": {...}},
     "mgs": {...}, "goalie": {... "sogp_hgc": r ...}, "mgs_roger_experts": n,
     "mgs_roger_experts_per_seed": [n, ...], "mse": {...}, "wall_seconds": s}

rates (mean over seeds) in [0, 1]; ``mgs_roger_experts`` is the mean over seeds of the
experts in ROGER's best particle. The ``mgs`` entry also carries ROGER's §5.3.2 rows
(``roger_meta``: the thesis' plurality mapping; ``roger_meta_shared``: shared experts) and
their ceiling ``subtask_meta`` (:mod:`research.meta_experts`).

``--rows-out FILE`` also writes every row in full (per seed and per location, the JSON of
``python -m research.evaluate_policy``), one line, so that the success-per-location plots
come from the same run: ``python -m research.plots --results FILE --out docs/img``.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from backend.sim.field_test import TRIAL_TICKS  # noqa: E402
from research.evaluate_policy import (  # noqa: E402
    KNOWN_ROWS,
    default_rows,
    evaluate_task,
    table,
)
from research.tasks import TARGET_RATIO, TASKS  # noqa: E402

QUICK_LOCATIONS = (2, 5, 7, 10)
QUICK_TICKS = 1800
EXTRA_ROWS: dict[str, tuple[str, ...]] = {"goalie": ("sogp_hgc",)}
"""Rows run for a task besides ``rows``: the goalie's learned figure in the thesis (§5.4) is
Human-Gated tutelage, here through the scripted correction gate."""


def experts_summary(per_seed: Sequence[int]) -> dict[str, Any]:
    """ROGER's number of experts on the multimap scorer for the JSON line: the mean over the
    seeds (rounded to a whole expert; each seed trains its own ROGER) and the per-seed counts.
    """
    counts = [int(n) for n in per_seed]
    if not counts:
        raise ValueError("no seeds")
    return {
        "mgs_roger_experts": round(sum(counts) / len(counts)),
        "mgs_roger_experts_per_seed": counts,
    }


def run(
    *,
    quick: bool = False,
    seeds: Sequence[int] = (0, 1, 2),
    tasks: Sequence[str] = tuple(TASKS),
    rows: Sequence[str] | None = None,
    log: bool = True,
    full_rows: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], list[str]]:
    """Evaluate; returns (the JSON summary, the printed tables). ``rows`` default to each
    task's :func:`~research.evaluate_policy.default_rows` (on the multimap scorer also
    ROGER's §5.3.2 meta-expert rows, the thesis' measure for ROGER there). A
    ``full_rows`` dict receives each task's rows in full (evaluate_policy's JSON)."""
    locations = list(QUICK_LOCATIONS) if quick else None
    trials = 1 if quick else None
    max_ticks = QUICK_TICKS if quick else TRIAL_TICKS
    seeds = list(seeds)[:1] if quick else list(seeds)
    out: dict[str, Any] = {}
    mse: dict[str, dict[str, float]] = {}
    tables = []
    t0 = time.perf_counter()
    for task in tasks:
        base = default_rows(task) if rows is None else rows
        res = evaluate_task(
            task,
            [*base, *(r for r in EXTRA_ROWS.get(task, ()) if r not in base)],
            seeds,
            trials=trials,
            locations=locations,
            max_ticks=max_ticks,
            log=(lambda m: print(m, file=sys.stderr, flush=True)) if log else None,
        )
        tables.append(table(task, res))
        d = {name: row.to_dict() for name, row in res.items()}
        if full_rows is not None:
            full_rows[task] = d
        entry: dict[str, Any] = {name: v["mean"] for name, v in d.items()}
        entry["std"] = {name: v["std"] for name, v in d.items()}
        hcc = entry.get("hcc")
        if hcc:
            entry["ratios"] = {k: round(entry[k] / hcc, 3) for k in d if k != "hcc"}
        entry["target_ratio"] = TARGET_RATIO[task]
        mse[task] = {name: v["mse"] for name, v in d.items() if "mse" in v}
        if task == "mgs" and "roger" in d:
            out.update(experts_summary(d["roger"]["experts"]))
        out[task] = entry
    out["mse"] = mse
    out["seeds"] = seeds
    out["quick"] = quick
    out["wall_seconds"] = round(time.perf_counter() - t0, 1)
    return out, tables


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.soccer", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="4 locations, 1 trial, 1 seed")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--task", nargs="+", default=list(TASKS), choices=sorted(TASKS))
    ap.add_argument(
        "--rows",
        nargs="+",
        choices=KNOWN_ROWS,
        help="only these rows (default: each task's own; the goalie adds sogp_hgc)",
    )
    ap.add_argument(
        "--rows-out",
        type=Path,
        default=None,
        help="also write every row in full (evaluate_policy's JSON) to this file",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    full: dict[str, Any] = {}
    try:
        summary, tables = run(
            quick=args.quick, seeds=args.seeds, tasks=args.task, rows=args.rows, full_rows=full
        )
    except ValueError as exc:  # e.g. a meta-expert row asked of a task without subtasks
        ap.error(str(exc))
    if args.rows_out is not None:
        full["wall_seconds"] = summary["wall_seconds"]
        args.rows_out.write_text(json.dumps(full) + "\n")
    for t in tables:
        print(t)
    for task in args.task:
        e = summary[task]
        ratios = ", ".join(f"{k}/hcc = {v:.2f}" for k, v in e.get("ratios", {}).items())
        hcc = f"hcc {e['hcc']:.2f}; " if "hcc" in e else ""
        print(f"{task}: {hcc}{ratios} (target {e['target_ratio']})")
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
