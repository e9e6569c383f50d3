"""Function-learning benchmark (thesis Table 4.2 and §4.3.1): LWPR, SOGP, ROGER and an exact GP.

Run ``python -m bench.functions [--json] [--quick] [--hand-tuned] [--cross-seeds K]
[--generated | --generated-only]``. It
prints a table of MSE per data set and learner, the thesis' figures beside ours, ratios
against the exact batch GP measured in the same run (the accuracy ceiling of a unimap learner
with the same kernel), and with ``--json`` one JSON object as the last line::

    {"boston": {"lwpr": mse, "sogp": mse, "roger": mse, "gp": mse}, "cross": {...},
     "synthetic": {...}, "sqrt": {...}, "sqrt_roger_experts": n,
     "kernel_settings": "ml2" | "hand_tuned", "kernels": {data set: {learner: [{w, noise}]}},
     "cross_seeds": {learner: {"mean", "sd", "per_seed"}}}   # the last with --cross-seeds

A learner whose module is not present yet is reported as ``null``.

Protocol
--------
* Inputs are min-max scaled to [-1, 1] and targets to [-1, 1] with the *training* split's
  minimum and maximum (learners expect unit-scaled data; see ``backend.learners.base``).
  Predictions are mapped back and every MSE is in the data set's original target units.
* Multimap MSE (synthetic, sqrt) is the squared distance to the nearest branch that exists
  at the test input (thesis §4.3.3); for unimap data it is the ordinary squared error.
* Online learners see every training pair once, in a fixed random order, except LWPR on
  Cross, which follows the LWPR authors' own example (``test_lwpr_2D.m``: 20 epochs over the
  500 points, init_D = 25 I, init_alpha = 250, meta learning at rate 250, full metric).
  The thesis ran LWPR single-pass ("we choose not to run in this fashion"); the other data
  sets do the same.
* The exact GP is fitted in batch on the same scaled training split with the same kernel
  ``exp(-Σ_j (x_j - x'_j)² / (2 w_j² d))`` and noise as SOGP/ROGER.
* Kernel (default): for the GP family (exact GP, SOGP, ROGER's experts) ``w`` and σ0² are
  fitted by ML-II (:func:`research.learners.hyperparams.fit_kernel`, ARD where the input has
  more than one dimension) on each split's unit-scaled *training* data only — per fold on
  Boston, never on test inputs. Exception: ROGER keeps the hand-set kernel on the two 1-D
  multimaps (``Settings.ml2_roger``), where ML-II explains the second branch as noise.
  ``--hand-tuned`` uses the hand-set kernel of ``SETTINGS`` for every learner (the settings
  of the figures before ML-II).
* Other hyper-parameters are per data set (table ``SETTINGS`` below, also in docs/learners.md).
  They were set by hand on this benchmark, as the thesis does not give its own; the thesis
  defaults (w = 0.1, σ0² = 0.1, β = 300, α = 0.5, P = 10) are kept wherever they work.

Data sets
---------
boston
    ``bench/data/boston_housing.csv`` (506 rows, 13 inputs, last column the median
    house value in $1000s); 10-fold cross-validation with a fixed permutation (seed 0); the
    MSE pools the 506 held-out predictions.
cross
    ``y = max(e^(−10 x1²), e^(−50 x2²), 1.25 e^(−5 (x1² + x2²)))`` + N(0, 0.1²), 500 points
    uniform in [−1, 1]²; tested noise-free on the 41 × 41 grid of [−1, 1]².
synthetic
    In the style of Meeds & Osindero (2006, Fig. 2), whose generator is not published: x
    uniform in [0, 10] except a gap (7, 8.5) with no data; everywhere the main branch
    ``f0(x) = 15 sin(0.7 x) + 0.8 x``; on the overlap region [2, 6] each point comes with
    probability ½ from a second branch ``f1(x) = f0(x) − 35``; noise N(0, 1). 400 training
    points (data seed 0); tested on 201 evenly spaced x in [0, 10] (gap included: the truth
    there is f0). Outputs of tens and an overlap over 40 % of the inputs make a unimap learner
    that averages the two branches pay up to (35/2)² there, ≈ 80-95 overall, which is the size
    of the thesis' LWPR figure (92.9); a multimap learner that keeps the branches apart pays
    only for the gap and for picking the wrong expert near the ends of the overlap. The
    layout (overlap, gap, offset) was chosen with that in mind; over data seeds 0, 1, 2 ROGER
    scored 6.8, 26.5 and 10.8 against 79-96 for the unimap learners.
sqrt
    ``y = ±√x + N(0, 0.05²)`` with a random sign, x uniform in [0, 1] (§4.3.1 draws x in
    [−1, 1]; √x is real only on [0, 1]); 300 training points, tested on 101 evenly spaced x.

Generated sets (``--generated``, or by name with ``--only``; issue 20, item 4)
--------------------------------------------------------------------------------
Not in Table 4.2: :mod:`bench.multimaps` (multimaps of 2–4 branches over 1–3-D inputs in
shuffled and branch-coherent order ``mm{B}b{D}d_{order}``, crossing lines
``lines2x{D}d_{order}``, heteroscedastic unimaps ``hetero{D}d``). ROGER runs them with the
branch-separating settings ``SEPARATING`` (its output gate, its experts' own noise, the
mode blend, the most probable expert, the pooled GP;
:class:`~backend.learners.roger.ROGERConfig`), on the multimaps with the
hand-set kernel (as on the two 1-D multimaps above), on the unimaps with ML-II unless
``--hand-tuned``; after training, ROGER's assignment is refined in batch (the split moves,
re-alignment and merges of :mod:`backend.learners.split_refinement`, under the sticky prior's
``stay`` of ``REFINE_STAYS`` that scores best). Each row also reports ``own``: per ROGER
seed, how many branches ended with an expert of their own
(:func:`bench.multimaps.branches_with_own_expert`, from the best particle's labels of the
training points, which only the benchmark can check against the branches), and
``branches``.
"""

from __future__ import annotations

import os

# One core, as documented: OpenBLAS threads only spin on matrices this small (SOGP on Boston
# took 7x the CPU time with them). Effective only if numpy is not imported yet (``-m`` runs).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.split_refinement import refine_splits_choosing_stay
from bench.multimaps import GENERATED, UNIMAPS, branches_with_own_expert

ALL_LEARNERS = ("lwpr", "sogp", "roger", "gp")
GP_FAMILY = ("sogp", "roger", "gp")
"""The learners whose kernel width and noise ML-II sets (all share the RBF kernel)."""
LEARNERS = ALL_LEARNERS
"""The learners run (a subset for tests); the others are reported as None."""
THESIS = {  # Table 4.2: (LWPR, ROGER) MSE
    "boston": (73.1, 68.5),
    "cross": (0.017, 0.004),
    "synthetic": (92.9, 22.2),
}


# -- settings -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Settings:
    """Hyper-parameters of every learner on one data set (scaled units)."""

    w: float | tuple[float, ...] = 0.1
    noise: float = 0.1
    capacity: int = 300
    alpha: float = 0.5
    particles: int = 10
    lwpr: dict[str, Any] = field(default_factory=dict)
    lwpr_epochs: int = 1
    roger: dict[str, Any] = field(default_factory=dict)
    roger_seeds: int = 5
    """ROGER samples the predicting expert (and resamples particles): its MSE is averaged over
    this many seeds, the thesis' "average mean squared error". On Cross ROGER usually keeps a
    single expert (it collapses to SOGP, thesis §4.3.3), but with the ML-II kernel some seeds
    split the data between two, so Cross is averaged over 5 seeds too."""
    refine_stays: tuple[float, ...] = ()
    """When set, ROGER's training is followed by the batch split refinement
    (:func:`~backend.learners.split_refinement.refine_splits_choosing_stay`): one refinement
    per ``stay`` of the sticky prior, the best-scoring kept."""
    ml2_roger: bool = True
    """Whether ROGER's experts take the ML-II kernel (unless ``--hand-tuned``). Off on the 1-D
    multimaps: ML-II on the mixed branches explains the second branch as noise (σ0² ≈ 1 on
    unit-scaled targets, widths of the whole input range), which ruins ROGER's branch
    separation, so ROGER keeps the hand-set ``w`` and ``noise`` there."""


SETTINGS: dict[str, Settings] = {
    "boston": Settings(w=0.4, noise=0.01, lwpr={"init_D": 4.0}),
    "cross": Settings(
        w=0.14,
        noise=0.05,
        lwpr={"init_D": 25.0, "init_alpha": 250.0, "meta": True, "diag_only": False},
        lwpr_epochs=20,
    ),
    "synthetic": Settings(
        w=0.15,
        noise=0.02,
        lwpr={"init_D": 100.0},
        roger={"lambda0": 0.003},
        ml2_roger=False,
    ),
    "sqrt": Settings(w=0.5, noise=0.01, lwpr={"init_D": 25.0}, ml2_roger=False),
}


# -- data -----------------------------------------------------------------------------------
@dataclass
class Split:
    """One train/test split in original units; ``branches`` (n_test, B) are the noise-free
    outputs that exist at each test input (NaN where a branch does not exist)."""

    X: np.ndarray
    Y: np.ndarray
    Xt: np.ndarray
    branches: np.ndarray


DATA_DIR = Path(__file__).resolve().parent / "data"
"""Data files the benchmarks read (in the repository; sources in its README.md)."""


def boston_splits(folds: int = 10, seed: int = 0) -> Iterator[Split]:
    data = np.loadtxt(DATA_DIR / "boston_housing.csv", delimiter=",")
    X, y = data[:, :-1], data[:, -1]
    perm = np.random.default_rng(seed).permutation(len(X))
    for part in np.array_split(perm, folds):
        train = np.setdiff1d(perm, part)
        train = perm[np.isin(perm, train)]  # keep the permuted (random) presentation order
        yield Split(X[train], y[train, None], X[part], y[part, None])


def cross_fn(X: np.ndarray) -> np.ndarray:
    return np.max(
        np.stack(
            [
                np.exp(-10 * X[:, 0] ** 2),
                np.exp(-50 * X[:, 1] ** 2),
                1.25 * np.exp(-5 * (X[:, 0] ** 2 + X[:, 1] ** 2)),
            ]
        ),
        axis=0,
    )


def cross_splits(n: int = 500, seed: int = 0) -> Iterator[Split]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    y = cross_fn(X) + rng.normal(0, 0.1, n)
    g = np.linspace(-1, 1, 41)
    a, b = np.meshgrid(g, g, indexing="ij")
    Xt = np.column_stack([a.ravel(), b.ravel()])
    yield Split(X, y[:, None], Xt, cross_fn(Xt)[:, None])


SYN_OVERLAP = (2.0, 6.0)
SYN_GAP = (7.0, 8.5)
SYN_OFFSET = 35.0


def synthetic_f0(x: np.ndarray) -> np.ndarray:
    return 15.0 * np.sin(0.7 * x) + 0.8 * x


def synthetic_splits(n: int = 400, seed: int = 0) -> Iterator[Split]:
    rng = np.random.default_rng(seed)
    x = np.empty(0)
    while len(x) < n:  # uniform on [0, 10] minus the gap
        c = rng.uniform(0, 10, n)
        x = np.concatenate([x, c[(c <= SYN_GAP[0]) | (c >= SYN_GAP[1])]])
    x = x[:n]
    lo, hi = SYN_OVERLAP
    second = (x >= lo) & (x <= hi) & (rng.uniform(size=n) < 0.5)
    y = synthetic_f0(x) - SYN_OFFSET * second + rng.normal(0, 1.0, n)
    xt = np.linspace(0, 10, 201)
    f1 = np.where((xt >= lo) & (xt <= hi), synthetic_f0(xt) - SYN_OFFSET, np.nan)
    yield Split(x[:, None], y[:, None], xt[:, None], np.column_stack([synthetic_f0(xt), f1]))


def sqrt_splits(n: int = 300, seed: int = 0, noise: float = 0.05) -> Iterator[Split]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, n)
    y = np.sign(rng.uniform(-1, 1, n)) * np.sqrt(x) + rng.normal(0, noise, n)
    xt = np.linspace(0, 1, 101)
    yield Split(x[:, None], y[:, None], xt[:, None], np.column_stack([np.sqrt(xt), -np.sqrt(xt)]))


DATASETS: dict[str, Callable[..., Iterator[Split]]] = {
    "boston": boston_splits,
    "cross": cross_splits,
    "synthetic": synthetic_splits,
    "sqrt": sqrt_splits,
}
TABLE_4_2 = tuple(DATASETS)
"""The thesis' data sets (the default run)."""

NOISE_FLOOR = 1e-6
"""The smallest noise a learner's Config accepts (``ge=1e-6``)."""
MULTIMAP_RATIO = 0.25
"""Issue 20's goal on the generated multimaps: ROGER's nearest-branch MSE ≤ ¼ of SOGP's."""
UNIMAP_RATIO = 1.5
"""... and on the generated unimaps within 1.5 × SOGP's MSE."""


def meets_goal(ratio: float | None, own: list[int], branches: int) -> bool:
    """Issue 20 item 4's goal for one generated set: ROGER / SOGP within
    :data:`UNIMAP_RATIO` on a unimap (one branch); within :data:`MULTIMAP_RATIO` and every
    branch an expert of its own on every ROGER seed (``own``) on a multimap."""
    if ratio is None:
        return False
    if branches == 1:
        return ratio <= UNIMAP_RATIO
    return ratio <= MULTIMAP_RATIO and bool(own) and min(own) == branches


REFINE_STAYS = (0.3, 0.95)
"""The sticky prior's ``stay`` under which ROGER's assignment of a generated set is refined
after training (the higher-scoring kept): about ``1 / B`` (no runs: points drawn i.i.d.
across 2–4 branches) and runs of ≈ 20 points (the coherent order's are 20–60)."""
SEPARATING: dict[str, Any] = {
    "output_gate": 1.0,
    "expert_noise": 2.0,
    "noise_anchors": 32,
    "blend": 2.0,
    "choice": "mode",
    "pooled": 3.0,
}
"""ROGER's branch-separating settings, used on every generated set (module docstring)."""
for _name, _gen in GENERATED.items():
    DATASETS[_name] = _gen  # type: ignore[assignment]  # GeneratedSplit has Split's fields
    SETTINGS[_name] = Settings(
        w=0.3,
        noise=0.01,
        roger=SEPARATING,
        roger_seeds=3,
        ml2_roger=_name in UNIMAPS,
        refine_stays=REFINE_STAYS,
    )


# -- scoring --------------------------------------------------------------------------------
class UnitScaler:
    """Min-max map of the training data onto [-1, 1] (constant columns map to 0)."""

    def __init__(self, A: np.ndarray) -> None:
        self.mid = (A.max(0) + A.min(0)) / 2
        half = (A.max(0) - A.min(0)) / 2
        self.half = np.where(half > 0, half, 1.0)

    def to_unit(self, A: np.ndarray) -> np.ndarray:
        return (A - self.mid) / self.half

    def from_unit(self, U: np.ndarray) -> np.ndarray:
        return U * self.half + self.mid


def multimap_se(pred: np.ndarray, branches: np.ndarray) -> np.ndarray:
    """Squared distance of each (1-D output) prediction to its nearest existing branch."""
    d2 = (branches - pred.reshape(-1, 1)) ** 2
    return np.nanmin(d2, axis=1)


def available(kind: str) -> type[Learner] | None:
    from backend.learners.registry import learner_class

    try:
        return learner_class(kind)
    except ValueError:
        return None


def make_online(kind: str, s: Settings, in_dim: int, seed: int) -> Learner | None:
    klass = available(kind)
    if klass is None:
        return None
    if kind == "lwpr":
        cfg = klass.Config(**s.lwpr)
    elif kind == "sogp":
        cfg = klass.Config(w=s.w, noise=s.noise, capacity=s.capacity)
    else:
        cfg = klass.Config(
            w=s.w,
            noise=s.noise,
            capacity=s.capacity,
            alpha=s.alpha,
            particles=s.particles,
            **s.roger,
        )
    return klass(in_dim, 1, cfg, seed=seed)


@dataclass
class Result:
    mse: dict[str, float | None]
    roger_experts: int | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    roger_experts_per_seed: list[int] = field(default_factory=list)
    kernels: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Per GP-family learner, the ``w`` and ``noise`` it used on each split."""
    own: list[int] = field(default_factory=list)
    """Generated sets: per ROGER seed, the branches that ended with an expert of their own."""
    branches: int | None = None


def fit_predict(kind: str, s: Settings, X: np.ndarray, Y: np.ndarray, Xt: np.ndarray, seed: int):
    """Unit-scaled predictions at ``Xt`` and the learner (None for the batch GP or a learner
    that is not available)."""
    if kind == "gp":
        from research.learners.gp import ExactGP

        return ExactGP(X.shape[1], w=s.w, noise=s.noise).fit(X, Y).predict(Xt)[0], None
    m = make_online(kind, s, X.shape[1], seed)
    if m is None:
        return None, None
    epochs = s.lwpr_epochs if kind == "lwpr" else 1
    rng = np.random.default_rng(seed + 1)
    for e in range(epochs):
        order = np.arange(len(X)) if e == 0 else rng.permutation(len(X))
        m.update_many(X[order], Y[order])
    if kind == "roger" and s.refine_stays:
        m, _stay, _ = refine_splits_choosing_stay(
            m, s.refine_stays, gate_power=1.0, rounds=2, merges=True
        )
    return m.predict_many(Xt)[0], m


def training_experts(m: Learner, n: int) -> np.ndarray:
    """The expert (uid) of each of the ``n`` training points in arrival order, in ROGER's
    best particle (its window must hold them all; −1 for a point it no longer holds)."""
    p = m.particles_[m.best_particle()]  # type: ignore[attr-defined]
    t = m.win_t_  # type: ignore[attr-defined]
    out = np.full(n, -1, dtype=np.int64)
    ok = (t >= 0) & (t < n)
    out[t[ok]] = p.z[ok]
    return out


def ml2_settings(s: Settings, X: np.ndarray, Y: np.ndarray) -> Settings:
    """``s`` with ``w`` and ``noise`` fitted by ML-II on the (unit-scaled) *training* data
    ``X``, ``Y`` of one split: ARD where the input has more than one dimension."""
    from research.learners.hyperparams import fit_kernel

    fit = fit_kernel(X, Y, ard=X.shape[1] > 1, seed=0)
    kw = fit.config_kwargs()
    # On a multimap ML-II may interpolate every point (σ0² ~ 1e-7): held to the learners'
    # own lower bound on the noise (backend/learners/bounds.py), which SOGP's Config enforces.
    kw["noise"] = max(kw["noise"], NOISE_FLOOR)
    return replace(s, **kw)


def learner_settings(kind: str, s: Settings, fitted: Settings | None) -> Settings:
    """The settings ``kind`` runs with: the ML-II ones for the GP family if fitted (ROGER
    only where ``s.ml2_roger``), else the hand-set ``s``."""
    if fitted is None or kind not in GP_FAMILY or (kind == "roger" and not s.ml2_roger):
        return s
    return fitted


def run_dataset(
    name: str,
    splits: list[Split],
    s: Settings,
    roger_seeds: int | None = None,
    hand_tuned: bool = False,
) -> Result:
    """MSE of every learner on the splits (pooled over splits, averaged over ROGER seeds).
    Unless ``hand_tuned``, the GP family's kernel comes from ML-II on each training split."""
    se: dict[str, list[np.ndarray]] = {k: [] for k in ALL_LEARNERS}
    seconds = dict.fromkeys(LEARNERS, 0.0)
    if not hand_tuned:
        seconds["ml2"] = 0.0
    kernels: dict[str, list[dict[str, Any]]] = {k: [] for k in GP_FAMILY if k in LEARNERS}
    experts: list[int] = []
    own: list[int] = []
    roger_seeds = s.roger_seeds if roger_seeds is None else roger_seeds
    for split in splits:
        xs, ys = UnitScaler(split.X), UnitScaler(split.Y)
        X, Y, Xt = xs.to_unit(split.X), ys.to_unit(split.Y), xs.to_unit(split.Xt)
        fitted = None
        if not hand_tuned and any(k in GP_FAMILY for k in LEARNERS):
            t0 = time.perf_counter()
            fitted = ml2_settings(s, X, Y)  # training split only: never the test inputs
            seconds["ml2"] += time.perf_counter() - t0
        for kind in LEARNERS:
            ks = learner_settings(kind, s, fitted)
            if kind in kernels:
                kernels[kind].append({"w": ks.w, "noise": ks.noise})
            for seed in range(roger_seeds if kind == "roger" else 1):
                t0 = time.perf_counter()
                pred_u, m = fit_predict(kind, ks, X, Y, Xt, seed)
                seconds[kind] += time.perf_counter() - t0
                if pred_u is None:
                    continue
                se[kind].append(multimap_se(ys.from_unit(pred_u)[:, 0], split.branches))
                if kind == "roger":
                    info = m.introspect()
                    experts.append(int(info["experts_per_particle"][info["best_particle"]]))
                    labels = getattr(split, "labels", None)
                    if labels is not None:
                        own.append(branches_with_own_expert(labels, training_experts(m, len(X))))
    mse = {k: (float(np.mean(np.concatenate(v))) if v else None) for k, v in se.items()}
    n_exp = int(np.median(experts)) if experts else None
    labels = getattr(splits[0], "labels", None)
    n_branches = len(np.unique(labels)) if labels is not None else None
    return Result(mse, n_exp, seconds, experts, kernels, own, n_branches)


def run(
    quick: bool = False,
    only: list[str] | None = None,
    roger_seeds: int | None = None,
    hand_tuned: bool = False,
    generated: bool = False,
) -> dict[str, Result]:
    """The Table 4.2 data sets (plus every generated one if ``generated``), or ``only``
    some; ``quick``: the two 1-D multimaps only (unless ``only`` says otherwise) with 150
    training points each; ``hand_tuned``: the hand-set kernel of ``SETTINGS`` for every
    learner instead of ML-II."""
    names = only or (["synthetic", "sqrt"] if quick else list(TABLE_4_2))
    if generated and not only:
        names = [*names, *GENERATED]
    out = {}
    for name in names:
        kwargs = {"n": 150} if quick and name in ("synthetic", "sqrt") else {}
        splits = list(DATASETS[name](**kwargs))
        out[name] = run_dataset(name, splits, SETTINGS[name], roger_seeds, hand_tuned)
    return out


def cross_over_seeds(seeds: int, hand_tuned: bool = False) -> dict[str, dict[str, Any]]:
    """Cross MSE of every learner on data seeds ``0 .. seeds-1``: mean, sd and per seed."""
    per: dict[str, list[float]] = {k: [] for k in ALL_LEARNERS}
    for seed in range(seeds):
        r = run_dataset("cross", list(cross_splits(seed=seed)), SETTINGS["cross"], None, hand_tuned)
        for k, v in r.mse.items():
            if v is not None:
                per[k].append(v)
    return {
        k: {
            "mean": float(np.mean(v)),
            "sd": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
            "per_seed": v,
        }
        for k, v in per.items()
        if v
    }


def fmt(v: float | None) -> str:
    return "     -" if v is None else f"{v:8.4g}"


def _round_kernel(k: dict[str, Any]) -> dict[str, Any]:
    w = k["w"]
    w = [float(f"{a:.4g}") for a in w] if isinstance(w, tuple) else float(f"{w:.4g}")
    return {"w": w, "noise": float(f"{k['noise']:.4g}")}


def report(results: dict[str, Result], hand_tuned: bool = False) -> dict[str, Any]:
    print(
        f"{'data set':10s} {'LWPR':>8s} {'SOGP':>8s} {'ROGER':>8s} {'GP':>8s} |"
        f" {'thesis LWPR':>11s} {'thesis ROGER':>12s} | ROGER/GP ROGER/SOGP  seconds"
    )
    summary: dict[str, Any] = {}
    for name, r in results.items():
        m = r.mse
        th = THESIS.get(name)
        ratios = [
            (m["roger"] / m[b]) if m["roger"] is not None and m[b] else None for b in ("gp", "sogp")
        ]
        print(
            f"{name:10s} {fmt(m['lwpr'])} {fmt(m['sogp'])} {fmt(m['roger'])} {fmt(m['gp'])} |"
            f" {fmt(th[0]) if th else '     -':>11s} {fmt(th[1]) if th else '     -':>12s} |"
            f" {fmt(ratios[0])} {fmt(ratios[1]):>10s}  "
            + " ".join(f"{k}={v:.1f}" for k, v in r.seconds.items())
        )
        summary[name] = m
        if r.branches is not None:
            summary[name] = {**m, "own": r.own, "branches": r.branches}
    generated = [n for n in results if results[n].branches is not None]
    if generated:
        print("generated sets: ROGER/SOGP and branches with an expert of their own per seed")
        for name in generated:
            r = results[name]
            ratio = r.mse["roger"] / r.mse["sogp"] if r.mse["roger"] and r.mse["sogp"] else None
            ok = meets_goal(ratio, r.own, r.branches)
            if name in UNIMAPS:
                goal = f"<= {UNIMAP_RATIO}"
            else:
                goal = f"<= {MULTIMAP_RATIO}, every branch its own expert"
            print(
                f"  {'ok ' if ok else 'NO '} {name:20s} ROGER/SOGP {fmt(ratio)} ({goal})"
                f"  own {r.own} of {r.branches}  experts {r.roger_experts_per_seed}"
            )
    if "sqrt" in results:
        summary["sqrt_roger_experts"] = results["sqrt"].roger_experts
        r = results["sqrt"]
        print(
            f"ROGER experts on the square root: {r.roger_experts} (median; per seed"
            f" {r.roger_experts_per_seed})"
        )
    summary["kernel_settings"] = "hand_tuned" if hand_tuned else "ml2"
    kernels: dict[str, Any] = {}
    print(
        "kernel (w, σ0²) per data set"
        + (" (hand-tuned)" if hand_tuned else " (ML-II on each training split; first split shown)")
    )
    for name, r in results.items():
        kernels[name] = {k: [_round_kernel(x) for x in v] for k, v in r.kernels.items()}
        for k, v in kernels[name].items():
            print(f"  {name:10s} {k:6s} w={v[0]['w']} σ0²={v[0]['noise']}")
    summary["kernels"] = kernels
    return summary


def report_cross_seeds(cs: dict[str, dict[str, Any]]) -> None:
    print("Cross over data seeds 0.." + str(len(next(iter(cs.values()))["per_seed"]) - 1) + ":")
    for k, v in cs.items():
        per = ", ".join(f"{a:.5f}" for a in v["per_seed"])
        print(f"  {k:6s} {v['mean']:.5f} ± {v['sd']:.5f}  ({per})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    ap.add_argument("--quick", action="store_true", help="only the 1-D multimaps, small data")
    ap.add_argument("--only", nargs="*", choices=list(DATASETS), help="data sets to run")
    ap.add_argument(
        "--generated",
        action="store_true",
        help="also the generated multimaps and unimaps of bench.multimaps (issue 20)",
    )
    ap.add_argument(
        "--generated-only",
        action="store_true",
        help="only the generated sets (the same as naming all of them with --only)",
    )
    ap.add_argument("--roger-seeds", type=int, help="override the per-data-set ROGER seeds")
    ap.add_argument(
        "--hand-tuned",
        action="store_true",
        help="the hand-set kernel widths and noise of SETTINGS instead of ML-II",
    )
    ap.add_argument(
        "--cross-seeds",
        type=int,
        default=0,
        metavar="K",
        help="also run Cross on data seeds 0..K-1 and report mean ± sd",
    )
    args = ap.parse_args(argv)
    if args.generated_only and (args.only or args.quick):
        ap.error("--generated-only runs every generated set: not with --only or --quick")
    only = list(GENERATED) if args.generated_only else args.only
    results = run(args.quick, only, args.roger_seeds, args.hand_tuned, args.generated)
    summary = report(results, args.hand_tuned)
    if args.cross_seeds > 0:
        cs = cross_over_seeds(args.cross_seeds, args.hand_tuned)
        report_cross_seeds(cs)
        summary["cross_seeds"] = cs
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
