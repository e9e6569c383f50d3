"""PNG plots of the soccer study for ``docs/results.md`` (issue #6 item 7).

Two figures:

* **Success per location** (thesis Table 5.1 as bars): from the JSON that
  ``python -m research.evaluate_policy ... --json`` prints as its last line, one
  ``success_per_location_<task>.png`` per task: grouped bars per field-test location, one bar
  per row (HCC, SOGP, ROGER, LWPR, ...), the pooled successes/attempts of each location; the
  legend gives each row's overall rate, ± its standard deviation over seeds when there are
  several seeds.
* **Learning curve**: success against the number of demonstration ticks the learner was
  trained on. The batch protocol (:mod:`research.train_batch`) records one HCC
  demonstration per location under seed ``s + DEMO_SEED_OFFSET``; for each size ``N`` a
  fresh learner is trained on at most ``N`` evenly spaced ticks per demonstrator FSM state
  (after the task's commanded-tick filter, as the batch protocol does) and field-tested under
  seed ``s``; the HCC's rate under the same seeds is drawn as a horizontal line.

``python -m research.plots --results ev.json [more.json ...] [--pool] [--save-merged F]
--out docs/img/ [--json]`` (``--pool``: a row in several files, e.g. one process per seed, is
pooled as further seeds rather than replaced)

``python -m research.plots --learning-curve --task ugs --learner sogp --sizes 500 1000
2000 --seeds 0 1 [--locations 1,2,..] [--trials 1] --out docs/img/ [--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from backend.sim.evaluate import parse_locations
from backend.sim.field_test import TRIAL_TICKS
from research.evaluate_policy import KNOWN_ROWS, field_test_hcc, field_test_policy
from research.hyperparams import training_settings
from research.tasks import LEARNERS, TASKS, get_task
from research.train_batch import (
    DEMO_SEED_OFFSET,
    commanded_ticks,
    make_learner,
    record_demonstrations,
    thin_per_state,
)
from research.train_hgc import GATES, train_hgc

FIGSIZE = (10.0, 4.0)
"""Inches; at :data:`DPI` the PNGs are 1000 × 400 pixels."""
DPI = 100


def _save(fig: Any, path: Path) -> Path:
    """Lay ``fig`` out, write it to ``path`` (making its directory) and close it."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return path


ROW_COLOURS = {
    "hcc": "#444444",
    "sogp": "#1f77b4",
    "roger": "#d62728",
    "lwpr": "#2ca02c",
    "roger_meta": "#ff7f0e",
    "roger_meta_shared": "#8c564b",
    "subtask_meta": "#9467bd",
    "sogp_hgc": "#17becf",
    "roger_hgc": "#e377c2",
    "lwpr_hgc": "#bcbd22",
    "roger_temporal": "#ff1493",
    "sogp_prev_action": "#9ecae1",
    "roger_temporal_hgc": "#7b2d4f",
    "sogp_prev_action_hgc": "#08519c",
    "subtask_meta_hgc": "#c5b0d5",
    "roger_meta_hgc": "#ffbb78",
}
"""One colour per row of :mod:`research.evaluate_policy` (``KNOWN_ROWS``), none shared, so a
row keeps its colour across the three tasks' figures."""

Log = Callable[[str], None]


def _pyplot() -> Any:
    """matplotlib's pyplot on the non-interactive Agg backend (no display on servers)."""
    try:
        import matplotlib
    except ImportError as exc:  # a venv made before matplotlib joined the dev extras
        raise ImportError(
            "research.plots needs matplotlib (in the dev extras): run `make install` "
            "or `pip install -e '.[dev]'`"
        ) from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------- per location


@dataclass(frozen=True)
class RowRates:
    """One row of one task as read from evaluate_policy's JSON."""

    row: str
    successes: np.ndarray  # (locations,) pooled over seeds
    attempts: np.ndarray  # (locations,)
    rates: list[float]  # per seed
    mean: float
    std: float


def parse_task_results(task: str, rows: dict[str, Any]) -> list[RowRates]:
    """Validate one task's part of an evaluate_policy JSON and return its rows.

    Raises
    ------
    ValueError
        On an unknown task or row, a missing key, or per-location lists that disagree.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    if not isinstance(rows, dict) or not rows:
        raise ValueError(f"{task}: expected a non-empty object of rows")
    out: list[RowRates] = []
    n_locs: int | None = None
    for name, d in rows.items():
        if name not in KNOWN_ROWS:
            raise ValueError(f"{task}: unknown row {name!r}; known: {list(KNOWN_ROWS)}")
        if not isinstance(d, dict):
            raise ValueError(f"{task}.{name}: expected an object")
        missing = [k for k in ("rates", "mean", "per_location") if k not in d]
        if missing:
            raise ValueError(f"{task}.{name}: missing keys {missing}")
        try:
            pairs = [tuple(int(v) for v in str(p).split("/")) for p in d["per_location"]]
            s = np.array([p[0] for p in pairs], dtype=int)
            n = np.array([p[1] for p in pairs], dtype=int)
        except (ValueError, IndexError) as exc:
            raise ValueError(f"{task}.{name}: per_location entries must be 's/n'") from exc
        if (n <= 0).any() or (s < 0).any() or (s > n).any():
            raise ValueError(f"{task}.{name}: per_location needs 0 <= s <= n, n >= 1")
        if n_locs is None:
            n_locs = len(s)
        elif len(s) != n_locs:
            raise ValueError(f"{task}: rows have different numbers of locations")
        rates = [float(r) for r in d["rates"]]
        out.append(RowRates(name, s, n, rates, float(d["mean"]), float(d.get("std", 0.0))))
    return out


def pool_rows(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """One evaluate_policy row from two runs of it under different seeds (e.g. a long row
    split into one process per seed): per-location counts summed, per-seed lists joined,
    mean and standard deviation over all the seeds recomputed, MSE averaged per seed."""
    for d in (a, b):
        missing = [k for k in ("rates", "per_location") if k not in d]
        if missing:
            raise ValueError(f"cannot pool a row missing {missing}")
    pa, pb = list(a["per_location"]), list(b["per_location"])
    if len(pa) != len(pb):
        raise ValueError("cannot pool rows over different numbers of locations")
    per = []
    for x, y in zip(pa, pb, strict=True):
        (sx, nx), (sy, ny) = (tuple(int(v) for v in str(q).split("/")) for q in (x, y))
        per.append(f"{sx + sy}/{nx + ny}")
    rates = [float(r) for r in (*a["rates"], *b["rates"])]
    out: dict[str, Any] = {
        "rates": rates,
        "mean": round(float(np.mean(rates)), 4),
        "std": round(float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0, 4),
        "per_location": per,
        "seconds": [*a.get("seconds", []), *b.get("seconds", [])],
    }
    mse = [*a.get("mse_per_seed", []), *b.get("mse_per_seed", [])]
    if mse:
        out["mse"] = round(float(np.mean(mse)), 5)
        out["mse_per_seed"] = mse
    facts = [*a.get("facts", []), *b.get("facts", [])]
    if facts:
        out["facts"] = facts
        if all("experts" in f for f in facts):
            out["experts"] = [f["experts"] for f in facts]
    return out


def load_results(paths: Sequence[Path], *, pool: bool = False) -> dict[str, list[RowRates]]:
    """Merge evaluate_policy JSON files (the last line of each file is the JSON object, so a
    saved stdout works as is); a later file's row replaces an earlier one of the same task,
    or with ``pool`` is pooled with it as further seeds (:func:`pool_rows`)."""
    merged = merge_results(paths, pool=pool)
    return {task: parse_task_results(task, rows) for task, rows in merged.items()}


def merge_results(paths: Sequence[Path], *, pool: bool = False) -> dict[str, dict[str, Any]]:
    """The merged rows of :func:`load_results` as evaluate_policy JSON (task → row → dict)."""
    merged: dict[str, dict[str, Any]] = {}
    for p in paths:
        text = Path(p).read_text().strip()
        if not text:
            raise ValueError(f"{p}: empty file")
        try:
            doc = json.loads(text.splitlines()[-1])
        except json.JSONDecodeError as exc:
            raise ValueError(f"{p}: last line is not JSON ({exc})") from exc
        if not isinstance(doc, dict):
            raise ValueError(f"{p}: expected a JSON object")
        for task, rows in doc.items():
            if task == "wall_seconds":
                continue
            if not isinstance(rows, dict):
                raise ValueError(f"{p}: {task!r} is not an object of rows")
            have = merged.setdefault(task, {})
            for name, row in rows.items():
                have[name] = pool_rows(have[name], row) if pool and name in have else row
    if not merged:
        raise ValueError("no task results in the given files")
    return merged


def plot_success_per_location(
    task: str,
    rows: Sequence[RowRates],
    out: Path,
    *,
    locations: Sequence[int] | None = None,
    note: str = "",
) -> Path:
    """Grouped bars of per-location success (pooled over seeds) for one task; returns the
    PNG's path (``out/success_per_location_<task>.png``)."""
    plt = _pyplot()
    n_locs = len(rows[0].successes)
    locs = list(locations) if locations is not None else list(range(1, n_locs + 1))
    if len(locs) != n_locs:
        raise ValueError(f"{len(locs)} location labels for {n_locs} locations")
    x = np.arange(n_locs)
    width = 0.8 / len(rows)
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    for i, r in enumerate(rows):
        frac = r.successes / r.attempts
        label = f"{r.row.upper()}  {100 * r.mean:.0f}%"
        if len(r.rates) > 1:
            label += f" ± {100 * r.std:.0f} ({len(r.rates)} seeds)"
        ax.bar(
            x - 0.4 + width * (i + 0.5),
            frac,
            width,
            label=label,
            color=ROW_COLOURS.get(r.row),
        )
    attempts = sorted({int(a) for r in rows for a in r.attempts})
    ax.set_xticks(x, [str(v) for v in locs])
    ax.set_xlabel("field-test location")
    ax.set_ylabel("success (pooled over seeds)")
    ax.set_ylim(0, 1.05)
    title = f"{get_task(task).title}: success per location"
    title += f" ({'/'.join(map(str, attempts))} attempts each)"
    if note:
        title += f" — {note}"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, out / f"success_per_location_{task}.png")


# --------------------------------------------------------------------------- learning curve


@dataclass
class LearningCurve:
    """Success against demonstration ticks for one task and learner."""

    task: str
    learner: str
    sizes: list[int]  # max ticks per FSM state, ascending
    seeds: list[int]
    demonstration_ticks: list[list[int]] = field(default_factory=list)  # [size][seed]
    rates: list[list[float]] = field(default_factory=list)  # [size][seed]
    hcc_rates: list[float] = field(default_factory=list)  # [seed]
    recorded_ticks: list[int] = field(default_factory=list)  # [seed]
    hgc: list[dict[str, Any]] = field(default_factory=list)  # one per (seed, rounds) run
    seconds: float = 0.0
    hgc_gate: str = "confidence"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LearningCurve:
        """Inverse of :meth:`to_dict` (for re-plotting a saved ``--json`` output)."""
        try:
            curve = cls(
                d["task"],
                d["learner"],
                [int(v) for v in d["sizes"]],
                [int(v) for v in d["seeds"]],
                [[int(t) for t in ts] for ts in d["demonstration_ticks"]],
                [[float(r) for r in rs] for rs in d["rates"]],
                [float(r) for r in d["hcc_rates"]],
                [int(t) for t in d.get("recorded_ticks", [])],
                list(d.get("hgc", [])),
                float(d.get("seconds", 0.0)),
                str(d.get("hgc_gate", "confidence")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a learning curve: {exc!r}") from exc
        get_task(curve.task)
        if not (len(curve.sizes) == len(curve.rates) == len(curve.demonstration_ticks)):
            raise ValueError("learning curve: sizes, rates and ticks differ in length")
        return curve

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "learner": self.learner,
            "sizes": self.sizes,
            "seeds": self.seeds,
            "demonstration_ticks": self.demonstration_ticks,
            "mean_demonstration_ticks": [
                round(float(np.mean(t)), 1) for t in self.demonstration_ticks
            ],
            "rates": [[round(r, 4) for r in rs] for rs in self.rates],
            "mean_rates": [round(float(np.mean(rs)), 4) for rs in self.rates],
            "hcc_rates": [round(r, 4) for r in self.hcc_rates],
            "recorded_ticks": self.recorded_ticks,
            "hgc": self.hgc,
            "hgc_gate": self.hgc_gate,
            "seconds": round(self.seconds, 1),
        }


def learning_curve(
    task: str,
    learner: str,
    sizes: Sequence[int],
    seeds: Sequence[int] = (0,),
    *,
    trials: int | None = 1,
    locations: Sequence[int] | None = None,
    max_ticks: int = TRIAL_TICKS,
    hgc_rounds: int = 0,
    hgc_episode_ticks: int = 1800,
    hgc_gate: str = "confidence",
    log: Log | None = None,
) -> LearningCurve:
    """Field-test success of ``learner`` trained by the batch protocol on growing numbers of
    demonstration ticks (see the module docstring), with the HCC under the same seeds.

    ``sizes`` are caps on ticks per demonstrator FSM state; the ticks actually used (the
    x axis) are reported per size and seed and never decrease with the size.

    With ``hgc_rounds = R > 0`` the Human-Gated protocol's curve is added: for each seed and
    ``r = 1..R`` a fresh tutelage run (:func:`research.train_hgc.train_hgc`) of at most
    ``r`` rounds, its cumulative demonstration ticks and its field-test rate; a run whose
    gate stopped before ``r`` rounds ends that seed's curve (longer runs would repeat it).
    ``hgc_gate`` names the scripted gate (:data:`research.train_hgc.GATES`).
    """
    get_task(task)
    if learner not in LEARNERS:
        raise ValueError(f"unknown learner {learner!r}; known: {list(LEARNERS)}")
    if not sizes or any(int(s) < 1 for s in sizes):
        raise ValueError("sizes must be positive integers")
    if not seeds:
        raise ValueError("need at least one seed")
    say = log or (lambda _msg: None)
    t0 = time.perf_counter()
    curve = LearningCurve(task, learner, sorted({int(s) for s in sizes}), list(seeds))
    curve.hgc_gate = hgc_gate
    curve.demonstration_ticks = [[] for _ in curve.sizes]
    curve.rates = [[] for _ in curve.sizes]
    drop = training_settings(task, learner).drop_motion_ticks
    for s in seeds:
        hcc = field_test_hcc(task, s, trials, locations, max_ticks=max_ticks)
        curve.hcc_rates.append(hcc.success_rate)
        say(f"{task} seed {s} hcc {hcc.success_rate:.2f}")
        demos = record_demonstrations(
            task, s + DEMO_SEED_OFFSET, locations=locations, max_ticks=max_ticks
        )
        curve.recorded_ticks.append(len(demos))
        X, Y = demos.unit()
        keep = (
            np.flatnonzero(commanded_ticks(demos.actions, demos.episodes))
            if drop
            else np.arange(len(demos))
        )
        for i, size in enumerate(curve.sizes):
            # the batch protocol's selection (train_batch.training_indices), cap replaced
            idx = keep[thin_per_state(demos.states[keep], size)]
            model = make_learner(task, learner, s)
            if len(idx):
                model.update_many(X[idx], Y[idx])
            res = field_test_policy(model, task, s, trials, locations, max_ticks=max_ticks)
            curve.demonstration_ticks[i].append(len(idx))
            curve.rates[i].append(res.success_rate)
            say(f"{task} seed {s} {learner} size {size}: {len(idx)} ticks, {res.success_rate:.2f}")
        for r in range(1, hgc_rounds + 1):
            h = train_hgc(
                task,
                learner,
                s,
                locations=locations,
                max_rounds=r,
                episode_ticks=hgc_episode_ticks,
                gate=hgc_gate,
            )
            res = field_test_policy(h.learner, task, s, trials, locations, max_ticks=max_ticks)
            curve.hgc.append(
                {
                    "seed": s,
                    "rounds": len(h.rounds),
                    "demonstration_ticks": h.demonstration_ticks,
                    "rate": round(res.success_rate, 4),
                }
            )
            say(f"{task} seed {s} hgc {len(h.rounds)} rounds: {curve.hgc[-1]}")
            if len(h.rounds) < r:
                break
    curve.seconds = time.perf_counter() - t0
    return curve


def plot_learning_curve(curve: LearningCurve, out: Path, *, note: str = "") -> Path:
    """Success vs demonstration ticks (mean over seeds, ± sd), the HCC as a horizontal
    line; returns ``out/learning_curve_<task>_<learner>.png``."""
    plt = _pyplot()
    ticks = np.array([np.mean(t) for t in curve.demonstration_ticks])
    rates = np.array([np.mean(r) for r in curve.rates])
    sd = np.array([np.std(r, ddof=1) if len(r) > 1 else 0.0 for r in curve.rates])
    hcc = float(np.mean(curve.hcc_rates))
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    ax.errorbar(
        ticks,
        rates,
        yerr=sd if len(curve.seeds) > 1 else None,
        marker="o",
        capsize=3,
        color=ROW_COLOURS.get(curve.learner),
        label=f"{curve.learner.upper()} (batch protocol, "
        + (f"mean ± sd over {len(curve.seeds)} seeds)" if len(curve.seeds) > 1 else "1 seed)"),
    )
    for x, y, size in zip(ticks, rates, curve.sizes, strict=True):
        ax.annotate(f"≤{size}/state", (x, y), textcoords="offset points", xytext=(4, 6), fontsize=7)
    for seed in sorted({h["seed"] for h in curve.hgc}):
        pts = [h for h in curve.hgc if h["seed"] == seed]
        ax.plot(
            [h["demonstration_ticks"] for h in pts],
            [h["rate"] for h in pts],
            marker="s",
            linestyle=":",
            color="#ff7f0e",
            label=(
                f"Human-Gated ({curve.hgc_gate} gate), per round"
                if seed == min(curve.seeds)
                else None
            ),
        )
    ax.axhline(hcc, color=ROW_COLOURS["hcc"], linestyle="--", label=f"HCC {100 * hcc:.0f}%")
    ax.set_xlabel("demonstration ticks trained on (30 ticks = 1 s)")
    ax.set_ylabel("field-test success")
    ax.set_ylim(0, 1.05)
    # the Human-Gated points may lie beyond the batch sizes: keep them in view
    x_max = max([float(ticks.max()), *(float(h["demonstration_ticks"]) for h in curve.hgc)])
    ax.set_xlim(0, max(x_max * 1.08, 1))
    title = f"{get_task(curve.task).title}: {curve.learner.upper()} learning curve"
    if note:
        title += f" — {note}"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, out / f"learning_curve_{curve.task}_{curve.learner}.png")


# --------------------------------------------------------------------------- command


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.plots", description=__doc__)
    ap.add_argument("--results", nargs="+", type=Path, help="evaluate_policy --json outputs")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--note", default="", help="appended to each plot's title")
    ap.add_argument("--learning-curve", action="store_true")
    ap.add_argument(
        "--curve", nargs="+", type=Path, help="re-plot saved --learning-curve --json outputs"
    )
    ap.add_argument("--task", choices=sorted(TASKS), default="ugs")
    ap.add_argument("--learner", choices=list(LEARNERS), default="sogp")
    ap.add_argument("--sizes", nargs="+", type=int, default=[250, 500, 1000, 2000, 3000])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--trials", type=int, default=1, help="per location (default 1)")
    ap.add_argument(
        "--locations", type=parse_locations, default=None, help="e.g. 1,2,5 (default all)"
    )
    ap.add_argument(
        "--hgc-rounds", type=int, default=0, help="also the Human-Gated curve, up to N rounds"
    )
    ap.add_argument(
        "--hgc-gate", choices=list(GATES), default="confidence", help="the Human-Gated gate"
    )
    ap.add_argument(
        "--pool",
        action="store_true",
        help="pool a row found in several --results files as further seeds (one run per seed)",
    )
    ap.add_argument(
        "--save-merged", type=Path, default=None, help="write the merged --results JSON here"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    if not (args.results or args.learning_curve or args.curve):
        ap.error("give --results FILE ..., --curve FILE ... and/or --learning-curve")
    if args.trials < 1 or args.hgc_rounds < 0:
        ap.error("--trials must be >= 1 and --hgc-rounds >= 0")
    summary: dict[str, Any] = {"pngs": []}
    t0 = time.perf_counter()
    try:
        if args.results:
            if args.save_merged is not None:
                merged = merge_results(args.results, pool=args.pool)
                args.save_merged.write_text(json.dumps(merged) + "\n")
                print(f"wrote {args.save_merged}")
            for task, rows in load_results(args.results, pool=args.pool).items():
                path = plot_success_per_location(task, rows, args.out, note=args.note)
                summary["pngs"].append(str(path))
                print(f"wrote {path}")
        for p in args.curve or []:
            lines = Path(p).read_text().strip().splitlines()
            try:
                saved = json.loads(lines[-1])["learning_curve"] if lines else None
            except (json.JSONDecodeError, KeyError, TypeError) as exc:
                raise ValueError(f"{p}: last line is no learning-curve JSON") from exc
            if saved is None:
                raise ValueError(f"{p}: empty file")
            path = plot_learning_curve(LearningCurve.from_dict(saved), args.out, note=args.note)
            summary["pngs"].append(str(path))
            print(f"wrote {path}")
        if args.learning_curve:
            curve = learning_curve(
                args.task,
                args.learner,
                args.sizes,
                args.seeds,
                trials=args.trials,
                locations=args.locations,
                hgc_rounds=args.hgc_rounds,
                hgc_gate=args.hgc_gate,
                log=lambda m: print(m, file=sys.stderr, flush=True),
            )
            path = plot_learning_curve(curve, args.out, note=args.note)
            summary["pngs"].append(str(path))
            summary["learning_curve"] = curve.to_dict()
            print(f"wrote {path}")
    except (ValueError, OSError) as exc:
        ap.error(str(exc))
    summary["wall_seconds"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
