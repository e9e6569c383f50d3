"""Evaluate HCCs and batch-learned policies on the field test (thesis Table 5.1).

For each task and each seed ``s``: the HCC is field-tested under seed ``s``; each learner is
trained by the batch protocol on demonstrations recorded under ``s + 1000`` and field-tested
under ``s`` (fresh placement and sensing noise); its action MSE is measured against a
held-out demonstration set recorded under ``s + 2000`` ([-1, 1]-scaled actions, mean over
the 10 dimensions and the held-out ticks). Rates are reported per seed, as mean and standard
deviation over seeds, and per location as successes over attempts pooled over the seeds.

Rows ``<learner>_hgc`` (e.g. ``sogp_hgc``, not run unless asked) are the Human-Gated
protocol instead (:mod:`research.train_hgc`, the scripted correction gate: the HCC
takes over where the learner's action departs from its own), tutelage episodes under seed
``s + 3000`` of a fresh learner with the task's Human-Gated settings
(``TrainingSettings.hgc_config``), then the same field test under ``s`` and the same
held-out MSE; their facts give the demonstration ticks used.

Rows ``subtask_meta_hgc`` and ``roger_meta_hgc`` (multimap scorer, not run unless asked) are
the §5.3.2 meta-expert policy taught by the same correction gate
(:mod:`research.tutored_meta`): the pure ceiling and ROGER's grouping after tutelage.

``python -m research.evaluate_policy [--task ugs mgs goalie] [--learners hcc sogp roger
lwpr sogp_hgc ..] [--seeds 0 1 2] [--trials N] [--locations 1,2,..] [--demonstrator mgs_hold]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.roger import ROGER
from backend.learners.sogp import SOGPConfig
from backend.learners.split_refinement import refine_splits
from backend.sim.controllers import make_controller
from backend.sim.evaluate import parse_locations
from backend.sim.field_test import (
    TRIAL_TICKS,
    FieldTestResult,
    Policy,
    choose_locations,
    run_field_test,
)
from research.hyperparams import training_settings
from research.learners.episodes import policy_for
from research.learners.prev_action import SOGPPrevAction
from research.meta_experts import (
    SHARED_MIN_SHARE,
    MetaExpertPolicy,
    MetaExperts,
    build_meta_experts,
    meta_expert_config,
    subtask_experts,
)
from research.tasks import LEARNERS, TASKS, THESIS_PERCENT, get_task
from research.train_batch import (
    DEMO_SEED_OFFSET,
    HELDOUT_SEED_OFFSET,
    Demonstrations,
    learner_facts,
    record_demonstrations,
    train_on,
    training_set,
)
from research.train_hgc import train_hgc
from research.tutored_meta import tutor_meta_experts

META_ROW = "roger_meta"
"""ROGER's experts grouped into meta-experts by ground-truth subtask, run under the HCC's
transitioner: the thesis' §5.3.2 protocol (:mod:`research.meta_experts`), not ROGER's
own prediction (the ``roger`` row)."""
SHARED_META_ROW = "roger_meta_shared"
"""The same, with shared experts: an expert also serves every subtask that supplied at least
``SHARED_MIN_SHARE`` of its points (:func:`~research.meta_experts.build_meta_experts`)."""
META_ROWS: tuple[str, ...] = (META_ROW, SHARED_META_ROW)
ROWS: tuple[str, ...] = ("hcc", *LEARNERS)
"""The default rows of every task."""
ORACLE_ROW = "subtask_meta"
"""Diagnostic: one SOGP per ground-truth subtask under the HCC's transitioner — the §5.3.2
protocol with perfectly pure experts, i.e. its ceiling (not a learner)."""
HGC_SUFFIX = "_hgc"
HGC_ROWS: tuple[str, ...] = tuple(f"{k}{HGC_SUFFIX}" for k in LEARNERS)
"""Human-Gated rows (correction gate), one per learner; never among the default rows."""
HGC_GATE = "correction"
HGC_EPISODE_TICKS = 1800
"""A tutelage episode lasts at most a minute (train_hgc's default), or a trial if shorter."""
HGC_ROUNDS = 3
"""Rounds of tutelage at most (13 episodes each), chosen with the gate's settings on the
tuning seeds 10-12 (docs/results.md)."""
TUTORED_ORACLE_ROW = "subtask_meta_hgc"
"""Diagnostic: the ``subtask_meta`` ceiling after Human-Gated tutelage of the meta-expert
policy (:mod:`research.tutored_meta`); never among the default rows."""
TUTORED_META_ROW = "roger_meta_hgc"
"""ROGER taught by the batch pairs and the corrections of that tutelage, its experts grouped
by the thesis' plurality mapping; never among the default rows."""
TUTORED_ROWS: tuple[str, ...] = (TUTORED_ORACLE_ROW, TUTORED_META_ROW)
KNOWN_ROWS: tuple[str, ...] = (*ROWS, *META_ROWS, ORACLE_ROW, *HGC_ROWS, *TUTORED_ROWS)
META_TASKS: tuple[str, ...] = ("mgs",)
"""Tasks whose Table 5.1 figure for ROGER is the meta-expert protocol (the multimap scorer,
the task with subtasks; the goalie's FSM states are sweep directions, not subtasks)."""


def default_rows(task: str) -> tuple[str, ...]:
    """The rows ``evaluate_policy`` runs for ``task`` unless told: every learner, plus the
    §5.3.2 meta-expert rows and their ceiling on the multimap scorer."""
    return (*ROWS, *META_ROWS, ORACLE_ROW) if task in META_TASKS else ROWS


Log = Callable[[str], None]


def _field_test(
    make: Callable[[], Policy],
    name: str,
    task: str,
    seed: int,
    trials: int | None,
    locations: Sequence[int] | None,
    max_ticks: int,
) -> FieldTestResult:
    t = get_task(task)
    return run_field_test(
        make,
        t.game,
        trials or t.trials_per_location,
        seed,
        locations=locations,
        max_ticks=max_ticks,
        name=name,
    )


def field_test_policy(
    learner: Learner,
    task: str,
    seed: int,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    *,
    max_ticks: int = TRIAL_TICKS,
) -> FieldTestResult:
    """Field-test a trained learner as a policy (fresh adapter per trial,
    :func:`~research.learners.prev_action.policy_for`)."""
    return _field_test(
        lambda: policy_for(learner), learner.kind, task, seed, trials, locations, max_ticks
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
    controller = get_task(task).controller
    return _field_test(
        lambda: make_controller(controller), "hcc", task, seed, trials, locations, max_ticks
    )


def field_test_meta(
    meta: MetaExperts,
    task: str,
    seed: int,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    *,
    max_ticks: int = TRIAL_TICKS,
) -> FieldTestResult:
    """Field-test meta-experts under the task's HCC transitioner (§5.3.2 protocol)."""
    controller = get_task(task).controller
    return _field_test(
        lambda: MetaExpertPolicy(meta, lambda: make_controller(controller)),
        META_ROW,
        task,
        seed,
        trials,
        locations,
        max_ticks,
    )


def meta_action_mse(meta: MetaExperts, heldout: Demonstrations) -> float:
    """Action MSE of the meta-experts on held-out demonstrations, each tick predicted by the
    meta-expert of the demonstrator's state on that tick (the transitioner is exact there)."""
    X, Y = heldout.unit()
    err = [
        np.mean((meta.models[int(s)].predict_mean_var(x)[0] - y) ** 2)
        for x, y, s in zip(X, Y, heldout.states, strict=True)
    ]
    return float(np.mean(err))


def action_mse(learner: Learner, heldout: Demonstrations) -> float:
    """Mean squared error of the learner's [-1, 1]-scaled actions against the held-out
    demonstrated ones (all 10 dimensions, all held-out ticks; the previous-action SOGP is
    given the demonstrated previous action, one-step ahead)."""
    X, Y = heldout.unit()
    if isinstance(learner, SOGPPrevAction):
        Y_hat = learner.predict_demonstrations(X, Y, heldout.episodes)
    else:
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


@dataclass(frozen=True)
class SeedRun:
    """What every row of one task needs under one evaluation seed: the field test's
    settings, the demonstrations (training and held-out) and the log.

    The row functions below take one of these instead of repeating its fields."""

    task: str
    seed: int
    trials: int | None
    locations: Sequence[int] | None
    max_ticks: int
    demos: Demonstrations
    heldout: Demonstrations
    say: Log

    @property
    def n_states(self) -> int:
        """FSM states of the task's HCC (the meta-experts' subtasks)."""
        return len(make_controller(get_task(self.task).controller).states)

    def roger_points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unit-scaled pairs and subtasks a batch ROGER is trained on, in order
        (:func:`~research.train_batch.training_set`)."""
        return training_set(self.demos, "roger")

    def field_test(self, learner: Learner) -> FieldTestResult:
        return field_test_policy(
            learner, self.task, self.seed, self.trials, self.locations, max_ticks=self.max_ticks
        )

    def field_test_meta(self, meta: MetaExperts) -> FieldTestResult:
        return field_test_meta(
            meta, self.task, self.seed, self.trials, self.locations, max_ticks=self.max_ticks
        )


def evaluate_task(
    task: str,
    rows: Sequence[str] = ROWS,
    seeds: Sequence[int] = (0, 1, 2),
    *,
    trials: int | None = None,
    locations: Sequence[int] | None = None,
    max_ticks: int = TRIAL_TICKS,
    log: Log | None = None,
    demonstrator: str | None = None,
) -> dict[str, RowResult]:
    """All rows of one task over ``seeds`` (see the module docstring for the protocol).

    ``demonstrator`` records the training and held-out demonstrations with that controller
    instead of the task's HCC (:func:`~research.train_batch.record_demonstrations`);
    the HCC row and the meta-experts' transitioner stay the task's HCC."""
    get_task(task)
    unknown = [r for r in rows if r not in KNOWN_ROWS]
    if unknown or not rows:
        raise ValueError(f"unknown rows {unknown}; known: {list(KNOWN_ROWS)}")
    for r in (*META_ROWS, ORACLE_ROW, *TUTORED_ROWS):
        if r in rows and task not in META_TASKS:
            raise ValueError(f"the {r} row is defined for {list(META_TASKS)} only")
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
        kinds = [r for r in rows if r in LEARNERS]
        meta_rows = [r for r in rows if r in META_ROWS]
        if meta_rows and "roger" not in kinds:
            kinds.append("roger")  # trained for the meta-experts, not reported as a row
        hgc_rows = [r for r in rows if r in HGC_ROWS]
        tutored_rows = [r for r in rows if r in TUTORED_ROWS]
        if not kinds and not hgc_rows and not tutored_rows and ORACLE_ROW not in rows:
            continue
        ctx = SeedRun(
            task,
            s,
            trials,
            locations,
            max_ticks,
            *(
                record_demonstrations(
                    task,
                    s + offset,
                    locations=locations,
                    max_ticks=max_ticks,
                    demonstrator=demonstrator,
                )
                for offset in (DEMO_SEED_OFFSET, HELDOUT_SEED_OFFSET)
            ),
            say,
        )
        for name in hgc_rows:
            _hgc_row(out[name], ctx)
        for name in tutored_rows:
            _tutored_row(out[name], ctx)
        if ORACLE_ROW in rows:
            _oracle_row(out[ORACLE_ROW], ctx)
        for kind in kinds:
            t0 = time.perf_counter()
            learner, n, train_s = train_on(ctx.demos, kind, s)
            for name in meta_rows if kind == "roger" else ():
                _meta_row(out[name], learner, ctx)
            if kind in rows:
                _learner_row(out[kind], learner, n, train_s, t0, ctx)
    return out


def _record(
    row: RowResult, res: FieldTestResult, mse: float, facts: dict[str, Any], t0: float
) -> None:
    """Append one seed's field test (under the row's name), MSE, facts and wall time."""
    row.runs.append(replace(res, controller=row.row))
    row.mse.append(mse)
    row.facts.append(facts)
    row.seconds.append(time.perf_counter() - t0)


def _oracle_config(task: str) -> SOGPConfig:
    """The subtask-pure meta-experts' SOGP settings: the SOGP row's kernel, noise, capacity."""
    cfg = training_settings(task, "sogp").config
    return SOGPConfig(**{k: cfg[k] for k in ("w", "noise", "capacity") if k in cfg})


def _learner_row(
    row: RowResult, learner: Learner, n: int, train_s: float, t0: float, ctx: SeedRun
) -> None:
    """One seed of a batch learner's row, from the learner just trained on ``ctx.demos``
    (``n`` points in ``train_s`` seconds; ``t0`` when its training started)."""
    res = ctx.field_test(learner)
    facts = learner_facts(learner)
    facts.update(training_points=n, train_seconds=round(train_s, 1))
    _record(row, res, action_mse(learner, ctx.heldout), facts, t0)
    ctx.say(
        f"{ctx.task} seed {ctx.seed} {row.row} {res.success_rate:.2f} mse {row.mse[-1]:.4f} "
        f"{facts} ({row.seconds[-1]:.0f} s)"
    )


def _hgc_row(row: RowResult, ctx: SeedRun) -> None:
    """One seed of a Human-Gated row: tutelage with the correction gate, then field test."""
    t0 = time.perf_counter()
    kind = row.row.removesuffix(HGC_SUFFIX)
    hgc = train_hgc(
        ctx.task,
        kind,
        ctx.seed,
        locations=ctx.locations,
        gate=HGC_GATE,
        max_rounds=HGC_ROUNDS,
        episode_ticks=min(HGC_EPISODE_TICKS, ctx.max_ticks),
    )
    res = ctx.field_test(hgc.learner)
    facts = learner_facts(hgc.learner)
    facts.update(
        gate=hgc.gate,
        demonstration_ticks=hgc.demonstration_ticks,
        ticks=hgc.ticks,
        rounds=len(hgc.rounds),
        train_seconds=round(hgc.seconds, 1),
    )
    _record(row, res, action_mse(hgc.learner, ctx.heldout), facts, t0)
    ctx.say(
        f"{ctx.task} seed {ctx.seed} {row.row} {res.success_rate:.2f} mse {row.mse[-1]:.4f} {facts}"
    )


def _meta_row(row: RowResult, learner: Learner, ctx: SeedRun) -> None:
    """A §5.3.2 row (``row.row``: plurality or shared experts) for one seed, from the ROGER
    just trained on ``ctx.demos``."""
    if not isinstance(learner, ROGER):
        raise TypeError("the meta-expert protocol needs a ROGER")
    t0 = time.perf_counter()
    X, Y, S = ctx.roger_points()  # exactly what train_on fed the ROGER
    share = SHARED_MIN_SHARE if row.row == SHARED_META_ROW else None
    meta = build_meta_experts(
        learner,
        X,
        Y,
        S,
        ctx.n_states,
        min_share=share,
        config=meta_expert_config(learner, ctx.task),
    )
    res = ctx.field_test_meta(meta)
    facts = learner_facts(learner)
    facts.update(meta.summary())
    _record(row, res, meta_action_mse(meta, ctx.heldout), facts, t0)
    ctx.say(
        f"{ctx.task} seed {ctx.seed} {row.row} {res.success_rate:.2f} mse {row.mse[-1]:.4f} {facts}"
    )


def _oracle_row(row: RowResult, ctx: SeedRun) -> None:
    """The ceiling of the §5.3.2 protocol for one seed: ground-truth subtask SOGPs with the
    SOGP row's kernel and noise, trained on ROGER's training points."""
    t0 = time.perf_counter()
    X, Y, S = ctx.roger_points()
    meta = subtask_experts(X, Y, S, ctx.n_states, _oracle_config(ctx.task))
    res = ctx.field_test_meta(meta)
    _record(row, res, meta_action_mse(meta, ctx.heldout), meta.summary(), t0)
    ctx.say(f"{ctx.task} seed {ctx.seed} {ORACLE_ROW} {res.success_rate:.2f} mse {row.mse[-1]:.4f}")


def _tutored_row(row: RowResult, ctx: SeedRun) -> None:
    """One seed of a tutored meta-expert row: the batch pairs of ROGER's training set, then
    Human-Gated rounds of the meta-expert policy (:func:`tutor_meta_experts`)."""
    t0 = time.perf_counter()
    X, Y, S = ctx.roger_points()
    n_states = ctx.n_states
    episode_ticks = min(HGC_EPISODE_TICKS, ctx.max_ticks)
    n_locs = len(choose_locations(ctx.locations))
    learn = finish = None
    build: Callable[[np.ndarray, np.ndarray, np.ndarray], MetaExperts]
    learner: Learner | None = None
    if row.row == TUTORED_ORACLE_ROW:
        gp_cfg = _oracle_config(ctx.task)

        def build(Xb: np.ndarray, Yb: np.ndarray, Sb: np.ndarray) -> MetaExperts:
            return subtask_experts(Xb, Yb, Sb, n_states, gp_cfg)
    else:
        # The window must keep the label of every pair, the corrections included.
        window = len(X) + HGC_ROUNDS * n_locs * episode_ticks
        roger, _, _ = train_on(ctx.demos, "roger", ctx.seed, window=window)
        assert isinstance(roger, ROGER)
        learner = roger
        refine = training_settings(ctx.task, "roger").refine
        meta_cfg = meta_expert_config(roger, ctx.task)

        def build(Xb: np.ndarray, Yb: np.ndarray, Sb: np.ndarray) -> MetaExperts:
            return build_meta_experts(roger, Xb, Yb, Sb, n_states, config=meta_cfg)

        learn = roger.update
        if refine is not None:

            def finish() -> None:
                refine_splits(roger, **refine)

    tutored = tutor_meta_experts(
        ctx.task,
        ctx.seed,
        X,
        Y,
        S,
        build,
        learn=learn,
        finish=finish,
        rounds=HGC_ROUNDS,
        episode_ticks=episode_ticks,
        locations=ctx.locations,
    )
    res = ctx.field_test_meta(tutored.meta)
    facts = tutored.summary()
    facts["batch_points"] = len(X)
    if learner is not None:
        facts.update(learner_facts(learner))
    _record(row, res, meta_action_mse(tutored.meta, ctx.heldout), facts, t0)
    ctx.say(
        f"{ctx.task} seed {ctx.seed} {row.row} {res.success_rate:.2f} mse {row.mse[-1]:.4f} {facts}"
    )


def table(task: str, results: dict[str, RowResult]) -> str:
    """Thesis Table 5.1 layout for one task: per-location s/n pooled over seeds, then the
    mean % ± the standard deviation over seeds and the thesis' %."""
    any_row = next(iter(results.values()))
    locs = [r.location for r in any_row.runs[0].per_location]
    head = get_task(task).title.upper()
    width = max(14, *(len(name) + 2 for name in results))
    lines = [
        head,
        "LOCATION".ljust(width)
        + "".join(f"{i:>7}" for i in locs)
        + f"{'%':>6}{'±sd':>6}{'thesis':>8}",
    ]
    for name, row in results.items():
        d = row.to_dict()
        thesis = THESIS_PERCENT[task].get(name)
        lines.append(
            name.upper().ljust(width)
            + "".join(f"{s}/{n}".rjust(7) for s, n in row.pooled())
            + f"{100 * d['mean']:6.0f}{100 * d['std']:6.0f}"
            + (f"{thesis:>8}" if thesis is not None else f"{'–':>8}")
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    prog = "python -m research.evaluate_policy"
    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("--task", nargs="+", default=list(TASKS), choices=sorted(TASKS))
    ap.add_argument(
        "--learners",
        nargs="+",
        default=None,
        choices=list(KNOWN_ROWS),
        help=f"rows (default: all learners, plus {META_ROW} on mgs)",
    )
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--trials", type=int, default=None, help="per location (default 3; goalie 5)")
    ap.add_argument(
        "--locations", type=parse_locations, default=None, help="e.g. 1,2,5 (default all)"
    )
    ap.add_argument(
        "--demonstrator",
        default=None,
        help="controller recording the demonstrations (default the task's HCC; "
        "mgs_hold: the MGS HCC holding the kick while its motion plays)",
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
                args.learners or default_rows(task),
                args.seeds,
                trials=args.trials,
                locations=args.locations,
                log=lambda m: print(m, file=sys.stderr, flush=True),
                demonstrator=args.demonstrator,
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
