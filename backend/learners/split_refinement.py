"""Batch refinement of a trained ROGER's assignment: split moves under a sticky sequence prior.

The temporal ROGER runs it as its consolidation step
(:meth:`~backend.learners.roger_temporal.ROGERTemporal.consolidate`, settings
:class:`SplitRefinementConfig`): after a batch of demonstrations, in the crowd trainer, and
in a live session's learner process in the background.

ROGER's particle filter (:mod:`backend.learners.roger`) decides every point's expert once, on
arrival, and a new expert opens only when an empty gate and the SOGP prior explain the point
better than every existing expert do. In a 24-D input space an empty gate never does, so the
experts that exist early absorb everything near them, including points whose actions are
unlike theirs (on the multimap scorer: the end of the seek approach, the trap's check and the
start of the aim in one expert, docs/results.md). Point-wise Gibbs refinement (§4.2.3,
:meth:`ROGER.gibbs_refine`) cannot undo that: moving one point into a new expert is scored
just as badly as on arrival. This module adds the batch move that can, a *split* of a whole
expert (the split half of Jain & Neal's split–merge sampler), scored on the stored window
(every point the expert holds) in arrival order:

``score(z) = Σ_k [ g · log p_NIW(X_k) + Σ_{t∈k} log N(y_t | SOGP_k^{−t}(x_t)) ] + log p_stay(z)``

* ``log p_NIW(X_k)``: the closed-form Normal-Inverse-Wishart marginal likelihood of the
  expert's inputs (its gate, with ROGER's prior), tempered by ``g`` (``gate_power``; in 24-D
  the untempered gate marginal charges each extra expert ~300 covariance parameters' worth of
  Occam factor, and prefers one wide expert over subtask-pure ones by hundreds of nats).
* ``N(y_t | SOGP_k^{−t}(x_t))``: the output likelihood of each point under its expert's SOGP
  (rebuilt from the expert's points in arrival order) with the point's own term divided out
  (the cavity, as in :meth:`ROGER.gibbs_refine`): a leave-one-out predictive, so an expert is
  not rewarded for having memorised a point.
* ``log p_stay(z)``: a sticky change-point prior over the time-ordered stream
  (:func:`sticky_hmm_log_prior`, the HMM-style stickiness of the sticky HDP-HMM that §4.4.2
  cites): each tick stays in its run with probability ``stay``, a new run picks its expert
  by a CRP over runs. Contiguous runs are cheap; a split that chops runs into alternating
  pieces pays for every cut, so a split is accepted where the behaviour changes between
  runs. (Under the learner's own sticky CRP, eq. 6.1, halving an ``N``-point expert costs
  ≈ ``N · log 2`` nats whatever the data, which no output gain of a few hundred points
  pays for.)

Two proposals split an expert's points in two, each by a deterministic 2-means (seeded at the
two rows farthest apart): on the actions (two behaviours over one input region), and on the
leave-one-out residuals ``y − SOGP^{−t}(x)`` (the points the expert explains badly, grouped by
which way it misses: a second mode at an aliased input, such as the multimap scorer's single
"kick" tick among the aim ticks it follows). The better of the two is kept if it raises
``score`` (a greedy, maximum-a-posteriori move; the halves are offered again until nothing
improves or the expert cap is reached). After the splits, the whole stream is re-aligned to
the experts (the Viterbi path under the Markov form of the sticky prior, kept if it raises
``score``) and the splits are offered again (``rounds``). Changed experts' gates and SOGPs
are rebuilt from their points; the others are kept as they were. No state label is used:
only the inputs, the actions and their order.

Two options (on for the study's multimap scorer): ``transition_beta`` makes the prior's run
labels a Markov chain with per-expert transition counts (the HDP-HMM form), and
``context_splits`` adds proposals that split off an expert's runs grouped by the experts
around them (:func:`context_halves`). Together they separate a phase that recurs between
the same two experts, whose inputs and actions the 2-means proposals cannot tell from the
rest of its expert. The re-alignment's Viterbi pass keeps the Markov form of the CRP prior
(no transition counts); its path is kept only if it raises ``score`` under the prior in use.

Only the highest-weight particle (the one that predicts) is refined, and only when the window
holds all of its points (train with ``window`` ≥ the number of training points).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, Field
from scipy.special import multigammaln

from backend.learners.bounds import CONFIG
from backend.learners.niw import NIWGate, NIWPrior, student_t_logpdf
from backend.learners.roger import _LOG_2PI, ROGER, _Expert
from backend.learners.sogp import SOGP


class SplitRefinementConfig(BaseModel):
    """The settings of :func:`refine_splits` (its keyword arguments, documented there), as
    a learner Config holds them: strict, finite, bounded."""

    model_config = CONFIG

    gate_power: float = Field(0.3, gt=0, le=1)
    stay: float = Field(0.9, gt=0, lt=1)
    min_points: int = Field(20, ge=2, le=100_000)
    min_part: int = Field(5, ge=1, le=50_000)
    max_splits: int | None = Field(None, ge=0, le=100_000)
    max_experts: int | None = Field(-1, ge=-1, le=100_000)
    rounds: int = Field(1, ge=0, le=10)
    transition_beta: float | None = Field(None, gt=0, le=1e6)
    context_splits: bool = False


def window_holds_all(learner: ROGER) -> bool:
    """Whether the window holds every point of the predicting particle (the condition of
    :func:`refine_splits`): false once more points arrived than the window keeps."""
    p = learner.particles_[learner.best_particle()]
    valid = learner.win_t_ >= 0
    held = sum(e.n for e in p.experts)
    return held > 0 and held == int(np.sum(p.z[valid] >= 0))


@dataclass(frozen=True)
class SplitReport:
    """What :func:`refine_splits` did.

    Attributes
    ----------
    experts_before, experts_after : int
        Experts of the refined particle before and after.
    splits : int
        Accepted splits.
    proposals : int
        Splits scored.
    moved : int
        Points whose expert changed in the re-alignments.
    gain : float
        Total increase of ``score`` (nats).
    seconds : float
        Wall time.
    merges : int
        Accepted merges (``merges=True``).
    score : float
        ``score`` of the refined assignment.
    """

    experts_before: int
    experts_after: int
    splits: int
    proposals: int
    moved: int
    gain: float
    seconds: float
    merges: int = 0
    score: float = 0.0


def niw_log_marginal(X: np.ndarray, prior: NIWPrior) -> float:
    """``log p(X)`` of the rows of ``X`` under a Gaussian with the NIW ``prior`` integrated out."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    n, D = X.shape
    if n == 0:
        return 0.0
    k0, nu0 = prior.kappa0, prior.nu0
    m = X.mean(axis=0)
    R = X - m
    d = m - prior.mu0
    kn, nun = k0 + n, nu0 + n
    Ln = prior.lambda0 + R.T @ R + (k0 * n / kn) * np.outer(d, d)
    sign, logdet = np.linalg.slogdet(Ln)
    if sign <= 0:
        raise ValueError("scale matrix not positive definite")
    return float(
        -0.5 * n * D * math.log(math.pi)
        + multigammaln(0.5 * nun, D)
        - multigammaln(0.5 * nu0, D)
        + 0.5 * nu0 * prior.logdet0
        - 0.5 * nun * logdet
        + 0.5 * D * (math.log(k0) - math.log(kn))
    )


def sticky_hmm_log_prior(
    z: np.ndarray, stay: float, alpha: float, transition_beta: float | None = None
) -> float:
    """Log probability of the label sequence ``z`` under a sticky change-point prior.

    Each tick continues the current run with probability ``stay`` and ends it with
    ``1 − stay``; the label of each new run follows a CRP over runs, excluding the label just
    left: ``p(L_i = j) = m_j / (i − m_{L_{i−1}} + α)`` for a label that already has ``m_j``
    runs, ``α / (i − m_{L_{i−1}} + α)`` for a new one (the first run is new, probability
    1). The cost of a partition is then its number of runs, not the sizes of its experts
    (under the plain CRP, halving a 400-point expert costs ≈ 400 · log 2 nats whatever the
    data): the HMM-style sticky prior of the sticky HDP-HMM that §4.4.2 cites.

    ``transition_beta`` (``β > 0``) makes the run labels a Markov chain, as the HDP-HMM's
    are: the label after a run of ``a`` is drawn from ``a``'s own transition counts with
    that CRP as their base, ``p(L_i = j | L_{i−1} = a) = (n_{a→j} + β · crp(j)) / (n_{a→·}
    + β)``. A run that always follows the same expert and precedes the same expert (a
    subtask's middle phase between its first and last) is then cheap under its own expert,
    where the CRP alone makes every such run pay for not joining the most popular expert.
    ``None`` is the CRP alone (the limit ``β → ∞``).
    """
    z = np.asarray(z)
    T = len(z)
    if T == 0:
        return 0.0
    if not 0 < stay < 1:
        raise ValueError("stay must be in (0, 1)")
    if transition_beta is not None and not transition_beta > 0:
        raise ValueError("transition_beta must be > 0 (or None)")
    starts = np.r_[0, np.flatnonzero(z[1:] != z[:-1]) + 1]
    labels = z[starts]
    R = len(labels)
    out = (T - R) * math.log(stay) + (R - 1) * math.log1p(-stay)
    runs: dict[int, int] = {int(labels[0]): 1}
    moves: dict[tuple[int, int], int] = {}  # run transitions a -> j so far
    leaving: dict[int, int] = {}  # transitions out of a so far
    for i in range(1, R):
        j, prev = int(labels[i]), int(labels[i - 1])
        crp = (runs.get(j, 0) or alpha) / (i - runs[prev] + alpha)
        if transition_beta is None:
            out += math.log(crp)
        else:
            n_aj = moves.get((prev, j), 0)
            out += math.log(
                (n_aj + transition_beta * crp) / (leaving.get(prev, 0) + transition_beta)
            )
            moves[(prev, j)] = n_aj + 1
            leaving[prev] = leaving.get(prev, 0) + 1
        runs[j] = runs.get(j, 0) + 1
    return float(out)


def _two_means(Y: np.ndarray, iters: int = 25) -> np.ndarray:
    """0/1 labels of a deterministic 2-means of the rows of ``Y`` (seeded at the two rows
    farthest apart: the one farthest from the mean and the one farthest from that)."""
    a = int(np.argmax(((Y - Y.mean(axis=0)) ** 2).sum(axis=1)))
    b = int(np.argmax(((Y - Y[a]) ** 2).sum(axis=1)))
    c = Y[[a, b]].copy()
    lab = np.zeros(len(Y), dtype=np.int64)
    for _ in range(iters):
        d = ((Y[:, None, :] - c[None]) ** 2).sum(axis=2)
        new = np.argmin(d, axis=1)
        if np.all(new == lab) and _ > 0:
            break
        lab = new
        for j in range(2):
            if np.any(lab == j):
                c[j] = Y[lab == j].mean(axis=0)
    return lab


def context_halves(
    z: np.ndarray, rows: np.ndarray, max_groups: int = 4, min_runs: int = 3
) -> list[np.ndarray]:
    """Split proposals of the expert holding ``rows`` (sorted) by the context of its runs.

    A run is a maximal stretch of consecutive ticks of the expert; its context is the
    expert of the tick before it and of the tick after it. The runs are grouped by (before,
    after), by before and by after; each of the ``max_groups`` largest groups (in points) of
    each grouping with at least ``min_runs`` runs is one proposal: 1 on its runs' rows, 0 on
    the rest (the ``_two_means`` convention). What it finds is a phase that recurs in the
    same place of the stream, e.g. the middle keyframe of every trap held by the expert of
    the approach: the same inputs and nearly the same actions as the approach (so neither
    2-means proposal separates them), but always between the trap's first and last ticks.
    Uses only the order of the ticks and the experts' labels, never a subtask.
    """
    z = np.asarray(z)
    T = len(z)
    rows = np.asarray(rows)
    if len(rows) == 0:
        return []
    starts = rows[np.r_[True, np.diff(rows) > 1]]
    ends = rows[np.r_[np.diff(rows) > 1, True]]
    before = [int(z[s - 1]) if s > 0 else -1 for s in starts]
    after = [int(z[e + 1]) if e + 1 < T else -1 for e in ends]
    lengths = ends - starts + 1
    out: list[np.ndarray] = []
    for key in (lambda i: (before[i], after[i]), lambda i: before[i], lambda i: after[i]):
        groups: dict[object, list[int]] = {}
        for i in range(len(starts)):
            groups.setdefault(key(i), []).append(i)
        ranked = sorted(groups.values(), key=lambda g: -int(lengths[g].sum()))
        for g in ranked[:max_groups]:
            if len(g) < min_runs or len(g) == len(starts):
                continue
            mark = np.zeros(T, dtype=bool)
            for i in g:
                mark[starts[i] : ends[i] + 1] = True
            out.append(mark[rows].astype(np.int64))
    return out


class _Scorer:
    """``score`` terms of single experts (cached by their member rows)."""

    def __init__(self, learner: ROGER, X: np.ndarray, Y: np.ndarray, gate_power: float) -> None:
        self.learner = learner
        self.X, self.Y = X, Y
        self.g = gate_power
        self._cache: dict[bytes, tuple[float, np.ndarray]] = {}

    def build_gp(self, rows: np.ndarray) -> SOGP:
        L = self.learner
        gp = SOGP(L.in_dim, L.out_dim, L.gp_config_, seed=None)
        for r in rows:
            gp._update(self.X[r], self.Y[r])
        return gp

    def _loo(self, rows: np.ndarray) -> tuple[float, np.ndarray]:
        key = rows.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        L = self.learner
        gp = self.build_gp(rows)
        out = 0.0
        resid = np.empty((len(rows), self.Y.shape[1]))
        for i, r in enumerate(rows):
            mean, var = gp.predict_mean_var(self.X[r])
            mean, var = L._cavity(self.Y[r], mean, var)
            out += L._gauss_loglik(self.Y[r], mean, var)
            resid[i] = self.Y[r] - mean
        val = self.g * niw_log_marginal(self.X[rows], L.prior_) + out
        self._cache[key] = (val, resid)
        return val, resid

    def expert(self, rows: np.ndarray) -> float:
        """The expert's ``score`` term: tempered gate marginal + leave-one-out outputs."""
        return self._loo(rows)[0]

    def residuals(self, rows: np.ndarray) -> np.ndarray:
        """``y − E[y | SOGP^{−t}(x)]`` of each row: where the expert misses, and which way."""
        return self._loo(rows)[1]


def _gp_loglik_all(learner: ROGER, gp: SOGP, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``log N(y_t | SOGP(x_t))`` for every row (vectorised :meth:`SOGP.predict_mean_var`)."""
    n = gp.n_
    D = Y.shape[1]
    if n == 0:
        mean = np.zeros_like(Y)
        var = np.full(len(X), gp.k_star_ + gp.noise_)
    else:
        K = gp.kernel_.gram(X, gp.BV_[:n])
        mean = K @ gp.alpha_[:n]
        s2 = gp.k_star_ + np.einsum("ij,ij->i", K @ gp.C_[:n, :n], K)
        var = gp.noise_ + np.maximum(s2, 0.0)
    r2 = ((Y - mean) ** 2).sum(axis=1)
    return -0.5 * (D * (_LOG_2PI + np.log(var)) + r2 / var)


def _emissions(learner: ROGER, scorer: _Scorer, z: np.ndarray, labels: list[int]) -> np.ndarray:
    """``(T, K)`` log emission of every point by every expert of the partition ``z``:
    ``g · log St(x | gate) + log N(y | SOGP(x))``, leave-one-out for the expert holding it."""
    X, Y = scorer.X, scorer.Y
    T, K = len(X), len(labels)
    gates: list[NIWGate] = []
    E = np.empty((T, K))
    for j, u in enumerate(labels):
        rows = np.flatnonzero(z == u)
        gate = NIWGate(learner.prior_)
        for r in rows:
            gate.add(X[r])
        gates.append(gate)
        gp = scorer.build_gp(rows)
        E[:, j] = _gp_loglik_all(learner, gp, X, Y)
        for r in rows:  # the holder: score without the point (cavity, gate downdate)
            mean, var = gp.predict_mean_var(X[r])
            mean, var = learner._cavity(Y[r], mean, var)
            E[r, j] = learner._gauss_loglik(Y[r], mean, var)
    G = student_t_logpdf(X[:, None, :], gates)
    for j, u in enumerate(labels):
        for r in np.flatnonzero(z == u):
            g = gates[j].copy()
            try:
                g.remove(X[r])
            except ValueError:  # rounding broke the downdate: keep the point's own term
                continue
            G[r, j] = float(g.logpdf(X[r]))
    return E + scorer.g * G


def _viterbi(E: np.ndarray, log_stay: float, log_switch: np.ndarray) -> np.ndarray:
    """Most probable state path of an HMM with emissions ``E`` (T, K), self-transition
    ``log_stay`` and transition into ``j`` (from any other state) ``log_switch[j]``."""
    T, K = E.shape
    A = np.tile(log_switch, (K, 1))
    np.fill_diagonal(A, log_stay)
    delta = E[0] - math.log(K)
    back = np.empty((T, K), dtype=np.int64)
    for t in range(1, T):
        cand = delta[:, None] + A
        back[t] = np.argmax(cand, axis=0)
        delta = cand[back[t], np.arange(K)] + E[t]
    path = np.empty(T, dtype=np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def _realign(learner: ROGER, scorer: _Scorer, z: np.ndarray, stay: float) -> np.ndarray:
    """Viterbi path of the stream over the current experts (Markov form of the sticky
    prior: stay ``stay``, switch into ``j`` ∝ its runs)."""
    labels = [int(u) for u in np.unique(z)]
    E = _emissions(learner, scorer, z, labels)
    starts = np.r_[0, np.flatnonzero(z[1:] != z[:-1]) + 1]
    runs = np.array([np.sum(z[starts] == u) for u in labels], dtype=float)
    log_switch = math.log1p(-stay) + np.log(runs / runs.sum())
    path = _viterbi(E, math.log(stay), log_switch)
    return np.asarray(labels, dtype=np.int64)[path]


def _score(scorer: _Scorer, z: np.ndarray, stay: float, alpha: float, beta: float | None) -> float:
    total = sticky_hmm_log_prior(z, stay, alpha, beta)
    for u in np.unique(z):
        total += scorer.expert(np.flatnonzero(z == u))
    return total


def _ordered_window(learner: ROGER) -> np.ndarray:
    """The window slots of the predicting particle's points in arrival order; ValueError
    unless the window holds all of them."""
    p = learner.particles_[learner.best_particle()]
    valid = np.flatnonzero(learner.win_t_ >= 0)
    slots = valid[np.argsort(learner.win_t_[valid])]
    held = sum(e.n for e in p.experts)
    if held != int(np.sum(p.z[slots] >= 0)) or held == 0:
        raise ValueError(
            f"the window holds {int(np.sum(p.z[slots] >= 0))} of the particle's {held} points: "
            "train ROGER with window >= its training points to refine it"
        )
    return slots[p.z[slots] >= 0]


def assignment_score(
    learner: ROGER,
    *,
    stay: float,
    gate_power: float = 0.3,
    transition_beta: float | None = None,
) -> float:
    """``score`` (module docstring) of the predicting particle's assignment as it stands,
    under the sticky prior with ``stay``."""
    slots = _ordered_window(learner)
    p = learner.particles_[learner.best_particle()]
    scorer = _Scorer(learner, learner.win_X_[slots], learner.win_Y_[slots], gate_power)
    return _score(scorer, p.z[slots], stay, learner.config.alpha, transition_beta)


def refine_splits_choosing_stay(
    learner: ROGER, stays: Sequence[float], **options: Any
) -> tuple[ROGER, float, SplitReport]:
    """:func:`refine_splits` under each ``stay`` of ``stays`` (empirical Bayes over the sticky
    prior): a copy of ``learner`` is refined under each, and the copy whose refined
    assignment scores highest under its own prior is returned with its ``stay`` and
    report; ``learner`` is left as it was. Points that come in runs (a demonstrator
    repeating a subtask) make a high ``stay`` win; points whose branch is drawn afresh each
    time make a low one win, under which a split is not charged for chopping runs that are
    not there. ``options`` are :func:`refine_splits`'s (not ``stay``)."""
    if not stays:
        raise ValueError("need at least one stay")
    best: tuple[float, ROGER, float, SplitReport] | None = None
    for stay in stays:
        c = copy.deepcopy(learner)
        report = refine_splits(c, stay=stay, **options)
        if best is None or report.score > best[0]:
            best = (report.score, c, stay, report)
    assert best is not None
    return best[1], best[2], best[3]


def refine_splits(
    learner: ROGER,
    *,
    gate_power: float = 0.3,
    stay: float = 0.9,
    min_points: int = 20,
    min_part: int = 5,
    max_splits: int | None = None,
    max_experts: int | None = -1,
    rounds: int = 1,
    transition_beta: float | None = None,
    context_splits: bool = False,
    merges: bool = False,
) -> SplitReport:
    """Split the experts of ROGER's predicting particle where that raises ``score``.

    Parameters
    ----------
    learner
        A trained ROGER whose window holds every point of its highest-weight particle.
    gate_power
        ``g`` in (0, 1]: tempering of the gate marginal in ``score`` (1 is ROGER's model).
    stay
        Probability that the stream stays with the current expert from one tick to the next
        in the sticky change-point prior (:func:`sticky_hmm_log_prior`; expected run length
        ``1 / (1 − stay)`` ticks).
    min_points
        Experts with fewer points are not offered for a split.
    min_part
        A proposal leaving fewer points in either half is not scored.
    max_splits
        Stop after this many accepted splits (``None``: until nothing improves or the expert
        cap is reached).
    rounds
        Rounds of (splits, then a re-alignment of the whole stream): after the splits of a
        round the Viterbi path of the stream over the experts (emissions ``g · log St(x |
        gate) + log N(y | SOGP(x))``, leave-one-out for the expert holding the point; the
        Markov form of the sticky prior) is computed and kept if it raises ``score``. 0 does
        the splits only.
    max_experts
        Cap on the particle's experts after the splits; ``-1`` (default) means the learner's
        own ``max_experts``, ``None`` no cap.
    transition_beta
        ``β`` of the run prior's transition counts (:func:`sticky_hmm_log_prior`); ``None``
        (default) is the CRP over runs alone.
    merges
        After the rounds, merge pairs of experts while a merge raises ``score`` (the best
        pair first), and if any merged, run the rounds again: the halves that splits cut
        out of two *spliced* experts (each half of one branch and half of its neighbour)
        join the halves of their own branch.
    context_splits
        Also propose, for every expert, the splits of :func:`context_halves` (its runs
        grouped by the experts before and after them).

    Returns
    -------
    SplitReport

    Raises
    ------
    ValueError
        Bad settings, or the window does not hold all of the particle's points.
    """
    if not 0 < gate_power <= 1:
        raise ValueError("gate_power must be in (0, 1]")
    if transition_beta is not None and not transition_beta > 0:
        raise ValueError("transition_beta must be > 0 (or None)")
    if min_part < 1 or min_points < 2 * min_part:
        raise ValueError("need min_part >= 1 and min_points >= 2 * min_part")
    t0 = time.perf_counter()
    p = learner.particles_[learner.best_particle()]
    slots = _ordered_window(learner)
    X = learner.win_X_[slots]
    Y = learner.win_Y_[slots]
    z = p.z[slots].copy()
    cfg = learner.config
    cap = cfg.max_experts if max_experts == -1 else max_experts
    scorer = _Scorer(learner, X, Y, gate_power)
    z0 = z.copy()
    state = {"next": int(z.max()) + 1, "splits": 0, "proposals": 0, "merges": 0}

    def split_all(z: np.ndarray) -> np.ndarray:
        prior_now = sticky_hmm_log_prior(z, stay, cfg.alpha, transition_beta)
        queue = sorted({int(u) for u in z}, key=lambda u: -int(np.sum(z == u)))
        while queue:
            if max_splits is not None and state["splits"] >= max_splits:
                break
            if cap is not None and len(np.unique(z)) >= cap:
                break
            u = queue.pop(0)
            rows = np.flatnonzero(z == u)
            if len(rows) < min_points:
                continue
            best: tuple[float, np.ndarray, float] | None = None
            halves = [_two_means(Y[rows]), _two_means(scorer.residuals(rows))]
            if context_splits:
                halves += context_halves(z, rows)
            for half in halves:
                a, b = rows[half == 0], rows[half == 1]
                if len(a) < min_part or len(b) < min_part:
                    continue
                state["proposals"] += 1
                z_try = z.copy()
                z_try[b] = state["next"]
                prior_try = sticky_hmm_log_prior(z_try, stay, cfg.alpha, transition_beta)
                d = (
                    scorer.expert(a)
                    + scorer.expert(b)
                    - scorer.expert(rows)
                    + prior_try
                    - prior_now
                )
                if best is None or d > best[0]:
                    best = (d, z_try, prior_try)
            if best is not None and best[0] > 0:
                z, prior_now = best[1], best[2]
                queue.extend([u, state["next"]])
                queue.sort(key=lambda v: -int(np.sum(z == v)))
                state["next"] += 1
                state["splits"] += 1
        return z

    def score(z: np.ndarray) -> float:
        return _score(scorer, z, stay, cfg.alpha, transition_beta)

    def run_rounds(z: np.ndarray) -> tuple[np.ndarray, int]:
        moved = 0
        for r in range(max(int(rounds), 0) + 1):
            z = split_all(z)
            if r == rounds:
                break
            aligned = _realign(learner, scorer, z, stay)
            if score(aligned) > score(z):
                moved += int(np.sum(aligned != z))
                z = aligned
        return z, moved

    def merge_all(z: np.ndarray) -> np.ndarray:
        now = score(z)
        while True:
            labels = np.unique(z)
            best: tuple[float, np.ndarray] | None = None
            for i, a in enumerate(labels):
                for b in labels[i + 1 :]:
                    z_try = np.where(z == b, a, z)
                    s_try = score(z_try)
                    if s_try > now and (best is None or s_try > best[0]):
                        best = (s_try, z_try)
            if best is None:
                return z
            now, z = best
            state["merges"] += 1

    score0 = score(z)
    z, moved = run_rounds(z)
    if merges:
        merged = merge_all(z)
        if not np.array_equal(merged, z):
            z, more = run_rounds(merged)
            moved += more
    final = score(z)
    before = len(p.experts)
    # Rebuild every expert whose membership changed (same label, same rows: kept as is).
    rebuild = {
        int(u)
        for u in np.unique(z)
        if not np.array_equal(np.flatnonzero(z == u), np.flatnonzero(z0 == u))
    }
    if rebuild or len(np.unique(z)) != len(np.unique(z0)):
        _rebuild(learner, p, slots, z, rebuild, scorer)
    splits, proposals = state["splits"], state["proposals"]
    return SplitReport(
        before,
        len(p.experts),
        splits,
        proposals,
        moved,
        final - score0,
        time.perf_counter() - t0,
        state["merges"],
        final,
    )


def _rebuild(
    learner: ROGER,
    p: object,
    slots: np.ndarray,
    z: np.ndarray,
    rebuild: set[int],
    scorer: _Scorer,
) -> None:
    """Replace the particle's experts by the refined partition (rebuilt where it changed)."""
    by_uid = {e.uid: e for e in p.experts}  # type: ignore[attr-defined]
    experts: list[_Expert] = []
    relabel: dict[int, int] = {}
    for u in np.unique(z):
        u = int(u)
        if u not in rebuild:
            experts.append(by_uid[u])
            relabel[u] = u
            continue
        rows = np.flatnonzero(z == u)
        gate = NIWGate(learner.prior_)
        for r in rows:
            gate.add(scorer.X[r])
        gp = scorer.build_gp(rows)
        uid = learner._new_uid()
        lineage = by_uid[u].lineage if u in by_uid else uid
        e = _Expert(uid, lineage, gate, gp)
        learner.finish_expert(e, scorer.X[rows], scorer.Y[rows])
        experts.append(e)
        relabel[u] = uid
    p.experts = experts  # type: ignore[attr-defined]
    p.z[slots] = [relabel[int(u)] for u in z]  # type: ignore[attr-defined]
    p.last = relabel[int(z[-1])]  # type: ignore[attr-defined]
    learner.version_ += 1
    learner._rebuild_bank()  # the particle's experts changed: new gate-bank rows


__all__ = [
    "SplitRefinementConfig",
    "SplitReport",
    "context_halves",
    "niw_log_marginal",
    "refine_splits",
    "sticky_hmm_log_prior",
    "window_holds_all",
]
