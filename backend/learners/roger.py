"""ROGER: Realtime Overlapping Gaussian Expert Regression (thesis ch. 4, Algorithm 4.2).

An infinite mixture of SOGP experts. Each expert is an input gate (a Gaussian with a
Normal-Inverse-Wishart prior integrated out, :mod:`backend.learners.niw`) and an SOGP output
model; the assignment of points to experts follows a Chinese restaurant process. The posterior
over assignments is tracked by a particle filter:

* **Inference** (§4.2.1). Every particle ``p`` proposes each of its experts and one new, empty
  expert for the new pair (``K⁺`` putative particles per particle), weighted by eq. 4.15,
  ``w_p · CRP(k) · St(x | gate_k) · N(y | SOGP_k(x))`` in log space. Fearnhead–Clifford
  optimal resampling (:mod:`backend.learners.resampling`) brings the putative set back to at
  most ``P`` distinct particles; only then does the chosen expert of each survivor absorb the
  point.
* **Prediction** (§4.2.2). The highest-weight particle is taken; one of its experts is sampled
  with probability ∝ CRP weight × gate density of ``x`` (never averaged, which would destroy a
  multimap); its SOGP mean is returned and its variance becomes the confidence. Off by
  default (issue 20, item 4): the most probable expert instead of a draw (``choice``), the
  mode of the predictive mixture it is in (``blend``), and one GP over every point standing
  in for that mode where the map is locally one function (``pooled``).
* **Gibbs refinement** (§4.2.3), :meth:`ROGER.gibbs_refine`, for idle time: evicts stored
  points and lets them re-choose an expert, then rebuilds the experts that changed.
* **Sticky CRP** (§4.4.2, eq. 6.1), off by default: the expert that took the previous point
  gets ``sticky`` extra pseudo-counts.

Sharing. Experts are shared by reference between particles and copied on write: when the
survivors that update an expert are all of the particles holding it, it is updated in place;
otherwise one copy is made and given to all of the updaters (updating the same expert with the
same pair gives the same result, so they can share it). Survivors that open a new expert share
one new expert. Memory therefore grows with the number of *distinct* experts, not with
``P × experts``. Within one tick every distinct expert is evaluated once (gate density and
SOGP predictive are cached by expert and input), and experts whose eq. 4.15 weight cannot come
within ``prune`` nats of the best candidate (the SOGP density is bounded by ``N(0; 0, σ0²)``)
skip the SOGP evaluation.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from backend.learners.base import Learner, LearnerConfig, LearnerFormatError
from backend.learners.bounds import CONFIG, BoundedWidth
from backend.learners.kernels import RBF
from backend.learners.niw import GateBank, NIWGate, NIWPrior, add_point, student_t_logpdf
from backend.learners.output_gate import (
    ExpertNoise,
    OutputGate,
    calibrated_loglik,
    extras_state,
    mode_blend,
    noise_scale,
    noise_state,
    restore_extras,
    restore_noise,
    standardised_sq,
)
from backend.learners.registry import register
from backend.learners.resampling import resample
from backend.learners.sogp import SOGP, SOGPConfig

_LOG_2PI = math.log(2.0 * math.pi)
_NEW_ROW = np.zeros(1, np.int64)  # gate-bank row 0, the empty gate: "open a new expert"


class ROGERConfig(LearnerConfig):
    """ROGER hyper-parameters (thesis settings by default, §4.3 / SPEC §5).

    Attributes
    ----------
    alpha : float
        CRP concentration: prior pseudo-count of a new expert.
    particles : int
        Number of particles ``P``.
    kappa0 : float
        NIW prior pseudo-count of the gate mean.
    lambda0 : float
        NIW prior scale: ``Λ0 = lambda0 · I`` (the thesis uses ``I``; inputs are unit-scaled).
    nu0 : float or None
        NIW prior degrees of freedom, must exceed ``D − 1``; ``None`` means ``D + 1`` (the
        least informative value whose prior mode ``Λ0/(ν0 + D + 1)`` is a proper covariance
        and whose predictive has 2 degrees of freedom, i.e. heavy tails, for an empty expert).
    mu0 : float
        NIW prior mean (every coordinate); 0 is the centre of the unit-scaled input space.
    w, noise, capacity : float, float, int
        SOGP settings of every expert: RBF length scale (a float, or one per input dimension
        for the ARD kernel), σ0², β (see :class:`SOGPConfig`).
    sticky : float
        Sticky CRP (eq. 6.1, in the sticky-HMM form the thesis cites): the expert that
        absorbed the previous point gets ``sticky`` extra pseudo-counts, and in prediction the
        expert used for the previous prediction does. 0 switches it off.
    window : int
        Points kept for :meth:`ROGER.gibbs_refine`: the most recent ``window`` pairs (one
        shared ring, plus one assignment per particle and point). Experts whose points have
        all stayed in the window can be rebuilt; older points stay where they are. 0 disables
        refinement and stores nothing.
    prune : float
        Putative particles whose eq. 4.15 log weight is bounded ``prune`` nats below the best
        one are dropped without evaluating their SOGP (weight < e^-prune of the best).
    max_experts : int or None
        A particle holding this many experts stops proposing a new one (a truncated CRP), so
        memory and tick time stay bounded on streams that keep entering unexplored input
        space (each full expert is ~1.5 MB at β = 300). Not in the thesis, whose robot runs
        had few experts; ``None`` removes the cap.
    gate_power : float
        Exponent ``g`` in (0, 1] on every gate density (inference, prediction and Gibbs):
        ``St(x | gate)^g``, a tempered input model. In high input dimension the gate
        densities of different experts differ by hundreds of nats and decide assignments
        outright; ``g < 1`` gives the output (SOGP) likelihood more say. 1 is the thesis'
        model (and the default: on the multimap scorer's data smaller values did not make the
        experts purer per subtask, docs/results.md).
    output_gate, output_lambda0, expert_noise, noise_anchors, blend
        The branch-separating settings (issue 20, item 4; docs/learners.md).
    choice : "sample" or "mode"
        Which expert of the best particle predicts: one drawn ∝ its choice probability (the
        thesis), or the most probable one. A draw sometimes takes an expert that has a
        sliver of probability at ``x`` and a different answer there: one such tick in a
        hundred is a large error on a unimap that ROGER has cut into pieces.
    pooled : float
        ``ρ > 0``: ROGER also keeps one SOGP over every point (the *pooled* GP, with its own
        record of standardised residuals like an expert's, ``expert_noise``), and predicts
        with it where the map is locally one function: its mean agrees with the chosen mode's
        (within ``blend`` standard deviations of the mode) and its residual scale near ``x``
        is at most ``ρ`` times that of the expert anchoring the mode. On a multimap it
        averages the branches, so its residuals hold their spread, far above an expert's;
        where the experts only cut one function into pieces (by input, or a noisy region
        into its upper and lower halves) its residuals are theirs, and it has every point
        instead of a share. Needs ``expert_noise`` and ``blend``. 0 = off.
    """

    model_config = CONFIG  # strict, finite, each field in a safe range (learners/bounds.py)

    alpha: float = Field(0.5, ge=1e-6, le=1e6)
    particles: int = Field(10, ge=1, le=10_000)
    kappa0: float = Field(0.1, ge=1e-6, le=1e6)
    lambda0: float = Field(1.0, ge=1e-6, le=1e6)
    nu0: float | None = Field(None, gt=0, le=1e6)  # > in_dim - 1: checked at the build
    mu0: float = Field(0.0, ge=-1e3, le=1e3)
    w: BoundedWidth = 0.1
    noise: float = Field(0.1, ge=1e-6, le=1e4)
    capacity: int = Field(300, ge=1, le=100_000)
    sticky: float = Field(0.0, ge=0, le=1e6)
    window: int = Field(1000, ge=0, le=10_000_000)
    prune: float = Field(30.0, gt=0, le=1e4)
    max_experts: int | None = Field(100, ge=1, le=100_000)
    gate_power: float = Field(1.0, gt=0, le=1)
    output_gate: float = Field(0.0, ge=0, le=1e3)
    output_lambda0: float = Field(0.01, ge=1e-6, le=1e6)
    expert_noise: float = Field(0.0, ge=0, le=1e6)
    noise_anchors: int = Field(0, ge=0, le=100_000)
    blend: float = Field(0.0, ge=0, le=1e3)
    choice: Literal["sample", "mode"] = "sample"
    pooled: float = Field(0.0, ge=0, le=1e6)

    @model_validator(mode="after")
    def _pooled_needs_its_tests(self) -> ROGERConfig:
        if self.pooled > 0 and not (self.expert_noise > 0 and self.blend > 0):
            raise ValueError(
                "pooled compares noise scales and means with the chosen mode's: "
                "it needs expert_noise > 0 and blend > 0"
            )
        return self


class _Expert:
    """One gate + SOGP, shared by reference between particles (copied on write)."""

    __slots__ = ("gate", "gp", "joint", "lineage", "noise", "row", "uid")

    def __init__(
        self, uid: int, lineage: int, gate: NIWGate, gp: SOGP, joint: NIWGate | None = None
    ) -> None:
        self.uid = uid
        self.lineage = lineage  # kept by copies: "the same expert" across copy-on-write
        self.gate = gate
        self.gp = gp
        self.row = -1  # its row in ROGER's gate bank while it is live
        self.joint = joint  # (x, y) Gaussian of the output gate; None when it is off
        self.noise: ExpertNoise | None = None  # its own noise scale (``expert_noise``)

    @property
    def n(self) -> int:
        return self.gate.n

    def nbytes(self) -> int:
        extra = 0
        if self.joint is not None:
            extra += self.joint.mu.nbytes + self.joint.chol.nbytes + self.joint.inv.nbytes
        if self.noise is not None:
            extra += self.noise.X.nbytes + self.noise.Z.nbytes
        return self.gp.nbytes + int(self.gate.mu.nbytes + self.gate.chol.nbytes) + int(extra)


class _Particle:
    """One hypothesis of the partition: its experts (and their gate-bank rows, in the same
    order), weight, last expert and window labels. ``experts`` and ``rows`` are never changed
    in place, so survivors of one parent can share them."""

    __slots__ = ("experts", "last", "log_w", "longest", "rows", "run", "trans", "z")

    def __init__(
        self, experts: list[_Expert], rows: np.ndarray, log_w: float, last: int, z: np.ndarray
    ) -> None:
        self.experts = experts
        self.rows = rows
        self.log_w = log_w
        self.last = last  # uid of the expert that absorbed the previous point, -1 if none
        self.z = z  # uid of the expert holding each window slot, -1 if none
        # Transition counts between experts' lineages {from: {to: count}}, kept by the
        # temporal ROGER (:mod:`backend.learners.roger_temporal`); None here.
        self.trans: dict[int, dict[int, float]] | None = None
        # The temporal ROGER's run lengths: of ``last`` so far, and each lineage's longest.
        self.run = 0
        self.longest: dict[int, int] | None = None


@register
class ROGER(Learner):
    """Infinite mixture of SOGP experts learned by a particle filter (multimap regression).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = rng.uniform(0, 1, (300, 1))
    >>> Y = np.sqrt(X) * rng.choice([-1.0, 1.0], (300, 1)) + 0.05 * rng.normal(size=(300, 1))
    >>> model = ROGER(1, 1, ROGER.Config(), seed=0)
    >>> model.update_many(X, Y)
    >>> y, conf = model.predict([0.64])
    >>> bool(abs(abs(y[0]) - 0.8) < 0.15)
    True
    """

    kind = "roger"
    Config = ROGERConfig
    config: ROGERConfig

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        cfg = self.config
        D = self.in_dim
        nu0 = float(D + 1) if cfg.nu0 is None else float(cfg.nu0)
        if not nu0 > D - 1:
            raise ValueError(f"nu0 must exceed in_dim - 1 = {D - 1}, got {nu0}")
        self.prior_ = NIWPrior(D, cfg.kappa0, nu0, cfg.lambda0, np.full(D, cfg.mu0))
        RBF(cfg.w, D)  # rejects an ARD width of the wrong length now, not at the first expert
        self.gp_config_ = SOGPConfig(w=cfg.w, noise=cfg.noise, capacity=cfg.capacity)
        self.noise_ = float(cfg.noise)
        self.prior_var_ = 1.0 + self.noise_  # k* + σ0² of the RBF kernel (k* = 1)
        self.empty_gate_ = NIWGate(self.prior_)
        self.output_gate_ = (
            OutputGate(self.prior_, self.out_dim, cfg.output_lambda0) if cfg.output_gate else None
        )
        self.pooled_: SOGP | None = None
        self.pooled_noise_: ExpertNoise | None = None
        if cfg.pooled > 0:
            self.pooled_ = SOGP(D, self.out_dim, self.gp_config_, seed=None)
            self.pooled_noise_ = ExpertNoise(D, cfg.noise_anchors)
        self.rng_ = np.random.default_rng(self.seed)
        self.next_uid_ = 0
        W = int(cfg.window)
        self.win_X_ = np.zeros((W, D))
        self.win_Y_ = np.zeros((W, self.out_dim))
        self.win_t_ = np.full(W, -1, dtype=np.int64)  # arrival index of each slot, -1 empty
        self.particles_: list[_Particle] = [
            _Particle([], np.zeros(0, np.int64), 0.0, -1, np.full(W, -1, np.int64))
        ]
        self.last_predicted_ = -1  # lineage of the expert used by the previous prediction
        self.version_ = 0
        self._rebuild_bank()
        self.n_seen_ = 0

    def _clear_cache(self) -> None:
        self._cache_key: tuple[bytes, int] | None = None
        self._cache_gate: np.ndarray | None = None
        self._cache_gp: dict[int, tuple[np.ndarray, float]] = {}

    # -- the gate bank: one row of gate statistics per live expert -------------------------
    def _rebuild_bank(self) -> None:
        """Give every live expert a fresh row (after a reset, a load or Gibbs moves). Row 0
        is the empty gate, the prior of a new expert."""
        self.bank_ = GateBank(self.prior_, rows=16)
        self.bank_.alloc(self.empty_gate_)
        self._row_expert: list[_Expert | None] = [None]
        for e in self._distinct_experts():
            self._give_row(e)
        for p in self.particles_:
            p.rows = np.fromiter((e.row for e in p.experts), np.int64, len(p.experts))
        self._clear_cache()

    def _give_row(self, e: _Expert) -> None:
        e.row = self.bank_.alloc(e.gate)
        while len(self._row_expert) <= e.row:
            self._row_expert.append(None)
        self._row_expert[e.row] = e

    def _new_uid(self) -> int:
        uid = self.next_uid_
        self.next_uid_ += 1
        return uid

    def _new_expert(self) -> _Expert:
        uid = self._new_uid()
        gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
        og = self.output_gate_
        e = _Expert(uid, uid, NIWGate(self.prior_), gp, og.new() if og else None)
        if self.config.expert_noise > 0:
            e.noise = ExpertNoise(self.in_dim, self.config.noise_anchors)
        self._give_row(e)
        return e

    def _copy_expert(self, e: _Expert) -> _Expert:
        joint = e.joint.copy() if e.joint is not None else None
        c = _Expert(self._new_uid(), e.lineage, e.gate.copy(), e.gp.copy(), joint)
        c.noise = e.noise.copy() if e.noise is not None else None
        self._give_row(c)
        return c

    # -- per-tick evaluation cache -------------------------------------------------------
    def _use_cache(self, x: np.ndarray) -> None:
        key = (x.tobytes(), self.version_)
        if key != self._cache_key:
            self._clear_cache()
            self._cache_key = key

    def _gate_rows(self, x: np.ndarray) -> np.ndarray:
        """Tempered gate log density of ``x`` for every bank row (row 0: a new expert),
        computed once per input and state."""
        if self._cache_gate is None:
            self._cache_gate = self.config.gate_power * self.bank_.logpdf(x)
        return self._cache_gate

    def _gp_mean_var(self, x: np.ndarray, e: _Expert) -> tuple[np.ndarray, float]:
        hit = self._cache_gp.get(e.uid)
        if hit is None:
            hit = e.gp.predict_mean_var(x)
            self._cache_gp[e.uid] = hit
        return hit

    def _y_loglik(
        self, x: np.ndarray, y: np.ndarray, mean: np.ndarray, var: float, e: _Expert
    ) -> float:
        """``log p(y | expert)``: the SOGP predictive, with the expert's own noise scale when
        ``expert_noise`` is on (:func:`output_gate.calibrated_loglik`)."""
        a0 = self.config.expert_noise
        if a0 <= 0:
            return self._gauss_loglik(y, mean, var)
        zs, zn = self._noise_at(x, e)
        return calibrated_loglik(y, mean, var, zs, zn, a0)

    def finish_expert(
        self, e: _Expert, X: np.ndarray, Y: np.ndarray, base: _Expert | None = None
    ) -> None:
        """Give an expert rebuilt from points ``X``, ``Y`` (Gibbs refinement, split moves) its
        output gate and noise record, when those are on: from ``base``'s (an expert older than
        the window that keeps its history) plus the points, else from the points alone. The
        noise record of a rebuilt expert counts each point as one standardised residual of
        1 (what the configured noise predicts), as no honest prediction of them is left."""
        og = self.output_gate_
        if og is not None:
            e.joint = base.joint.copy() if base is not None and base.joint is not None else og.new()
            for xv, yv in zip(X, Y, strict=True):
                e.joint.add(OutputGate.pair(xv, yv))
        if self.config.expert_noise > 0:
            rec = base.noise.copy() if base is not None and base.noise is not None else None
            rec = rec or ExpertNoise(self.in_dim, self.config.noise_anchors)
            for xv in X:
                rec.add(xv, float(self.out_dim), self.out_dim)
            e.noise = rec

    def _anchors(self) -> int | None:
        """Anchors of each expert's noise record; None when ``expert_noise`` is off."""
        return self.config.noise_anchors if self.config.expert_noise > 0 else None

    def _noise_at(self, x: np.ndarray, e: _Expert) -> tuple[float, float]:
        if e.noise is None:
            return 0.0, 0.0
        return e.noise.at(x, e.gp.kernel_)

    def _y_bound(self, x: np.ndarray, e: _Expert) -> float:
        """An upper bound of :meth:`_y_loglik` over ``y`` (the predictive variance ≥ σ0²)."""
        a0 = self.config.expert_noise
        zs, zn = self._noise_at(x, e)
        lam = 1.0 if a0 <= 0 else noise_scale(zs, zn, a0)
        return -0.5 * self.out_dim * (_LOG_2PI + math.log(lam * self.noise_))

    def _output_lp(self, x: np.ndarray, y: np.ndarray, experts: list[_Expert]) -> np.ndarray:
        """``log St(y | x)`` of each expert's output gate (:mod:`output_gate`)."""
        og = self.output_gate_
        assert og is not None
        rows = np.fromiter((e.row for e in experts), np.int64, len(experts))
        x_lp = self._gate_rows(x)[rows] / self.config.gate_power
        joints = [e.joint for e in experts]
        return og.cond_logpdf(x, y, joints, x_lp)  # type: ignore[arg-type]

    def _gauss_loglik(self, y: np.ndarray, mean: np.ndarray, var: float) -> float:
        r = y - mean
        return -0.5 * (len(r) * (_LOG_2PI + math.log(var)) + float(r @ r) / var)

    # -- inference -----------------------------------------------------------------------
    def _crp_log(self, p: _Particle, sticky_uid: int) -> np.ndarray:
        """log CRP prior of each expert of ``p`` and (last entry) of a new expert."""
        s = self.config.sticky
        counts = self.bank_.n[p.rows]
        total = counts.sum() + self.config.alpha
        if s > 0 and sticky_uid >= 0:
            for j, e in enumerate(p.experts):
                if e.uid == sticky_uid:
                    counts[j] += s
                    total += s
                    break
        prior = np.append(counts, self.config.alpha)
        with np.errstate(divide="ignore"):
            return np.log(prior) - math.log(total)

    def _crp_log_all(
        self,
        particles: list[_Particle],
        c_row: np.ndarray,
        c_par: np.ndarray,
        sizes: np.ndarray,
    ) -> np.ndarray:
        """``log w_p + log CRP`` of every candidate of every particle at once (no sticky
        bonus): :meth:`_crp_log` of each particle, concatenated, in one pass."""
        alpha = self.config.alpha
        counts = self.bank_.n[c_row]
        counts[c_row == 0] = alpha  # the new expert's pseudo-count
        # Per particle Σ counts + α: sums of whole numbers, then α, as in _crp_log.
        starts = np.cumsum(sizes) - sizes
        totals = np.add.reduceat(counts, starts)
        log_total = np.array([math.log(t) for t in totals.tolist()])
        log_w = np.array([p.log_w for p in particles])
        with np.errstate(divide="ignore"):
            crp = np.log(counts) - log_total[c_par]
        return log_w[c_par] + crp

    def _candidates_prior(
        self,
        particles: list[_Particle],
        c_row: np.ndarray,
        c_par: np.ndarray,
        sizes: np.ndarray,
    ) -> np.ndarray:
        """``log w_p`` plus the log prior of every candidate expert of every particle: the
        CRP (with the sticky bonus when ``sticky`` is set). The temporal ROGER's transition
        prior replaces it (:mod:`backend.learners.roger_temporal`)."""
        if self.config.sticky > 0:
            return np.concatenate([p.log_w + self._crp_log(p, p.last) for p in particles])
        return self._crp_log_all(particles, c_row, c_par, sizes)

    def _learn_pooled(self, x: np.ndarray, y: np.ndarray) -> None:
        """The pooled GP scores the point before absorbing it, as every expert does."""
        assert self.pooled_ is not None and self.pooled_noise_ is not None
        mean, var = self.pooled_.predict_mean_var(x)
        self.pooled_noise_.add(x, standardised_sq(y, mean, var), self.out_dim)
        self.pooled_.update(x, y)

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        if self.pooled_ is not None:
            self._learn_pooled(x, y)
        self._use_cache(x)
        particles = self.particles_
        cfg = self.config
        gate = self._gate_rows(x)
        new_y_lp = self._gauss_loglik(y, np.zeros(self.out_dim), self.prior_var_)

        # Candidates, particle by particle: each of its experts, then a new one (row 0).
        rows = []
        for p in particles:
            rows.append(p.rows)
            rows.append(_NEW_ROW)
        c_row = np.concatenate(rows)
        sizes = np.fromiter((len(p.rows) + 1 for p in particles), np.int64, len(particles))
        c_par = np.repeat(np.arange(len(particles)), sizes)
        lw = self._candidates_prior(particles, c_row, c_par, sizes)
        existing = c_row > 0
        lw[existing] += gate[c_row[existing]]
        og = self.output_gate_
        if og is not None:  # the output gate multiplies in (module output_gate)
            out = np.zeros(self.bank_.top)
            live = np.unique(c_row[existing])
            experts = [self._row_expert[j] for j in live]
            out[live] = cfg.output_gate * self._output_lp(x, y, experts)  # type: ignore[arg-type]
            lw[existing] += out[c_row[existing]]
            new_y_lp += cfg.output_gate * og.empty_cond_logpdf(x, y)
        new_at = np.cumsum(sizes) - 1
        lw[new_at] += gate[0] + new_y_lp
        if cfg.max_experts is not None:
            lw[new_at[sizes - 1 >= cfg.max_experts]] = -np.inf

        # Exact SOGP likelihoods only where they can matter (bound: var ≥ σ0²).
        y_bound = np.full(self.bank_.top, -0.5 * self.out_dim * (_LOG_2PI + math.log(self.noise_)))
        if existing.any():
            if cfg.expert_noise > 0:  # each expert's own noise scale moves its bound
                for j in np.unique(c_row[existing]):
                    y_bound[j] = self._y_bound(x, self._row_expert[j])  # type: ignore[arg-type]
            best = lw[~existing].max()
            bound = np.full(self.bank_.top, -np.inf)
            np.maximum.at(bound, c_row[existing], lw[existing] + y_bound[c_row[existing]])
            y_lp = np.full(self.bank_.top, -np.inf)
            for j in np.argsort(-bound, kind="stable"):
                if bound[j] < best - cfg.prune or bound[j] == -np.inf:
                    break  # the rest are bounded below the best, or rows of no candidate
                expert = self._row_expert[j]
                assert expert is not None
                mean, var = self._gp_mean_var(x, expert)
                y_lp[j] = self._y_loglik(x, y, mean, var, expert)
                best = max(best, bound[j] - y_bound[j] + y_lp[j])
            lw[existing] += y_lp[c_row[existing]]

        keep, new_w = resample(lw, cfg.particles, self.rng_)
        self._apply(x, y, particles, c_par[keep], c_row[keep], new_w)
        self.version_ += 1

    def _apply(
        self,
        x: np.ndarray,
        y: np.ndarray,
        parents: list[_Particle],
        c_par: np.ndarray,
        c_row: np.ndarray,
        weights: np.ndarray,
    ) -> None:
        """Build the surviving particles and let each chosen expert absorb ``(x, y)``."""
        top = self.bank_.top
        held = np.concatenate([parents[pi].rows for pi in c_par])
        holders = np.bincount(held, minlength=top)  # survivors holding each expert
        updaters = np.bincount(c_row[c_row > 0], minlength=top)  # ... and updating it
        target: dict[int, _Expert] = {}  # old row -> expert that absorbs the point
        for j in np.flatnonzero(updaters):
            e = self._row_expert[j]
            assert e is not None
            target[int(j)] = e if updaters[j] == holders[j] else self._copy_expert(e)
        fresh = self._new_expert() if np.any(c_row == 0) else None
        absorbing = list(target.values()) + ([fresh] if fresh is not None else [])
        add_point([e.gate for e in absorbing], x)
        if self.output_gate_ is not None:
            add_point([e.joint for e in absorbing], OutputGate.pair(x, y))  # type: ignore[misc]
        if self.config.expert_noise > 0:
            # Each absorbing expert's prediction for this point, made before it absorbs it
            # (a copy predicts what its original, cached by uid, did).
            d = self.out_dim
            for j, e in target.items():
                old = self._row_expert[j]
                assert old is not None
                mv = self._cache_gp.get(old.uid) or self._gp_mean_var(x, e)
                e.noise.add(x, standardised_sq(y, *mv), d)  # type: ignore[union-attr]
            if fresh is not None:
                z = standardised_sq(y, np.zeros(d), self.prior_var_)
                fresh.noise.add(x, z, d)  # type: ignore[union-attr]
        for e in absorbing:
            e.gp._update(x, y)
            self.bank_.store(e.row, e.gate)

        W = self.win_t_.shape[0]
        slot = self.n_seen_ % W if W else -1
        if W:
            self.win_X_[slot] = x
            self.win_Y_[slot] = y
            self.win_t_[slot] = self.n_seen_
        survivors: list[_Particle] = []
        for pi, c, w in zip(c_par, c_row, weights, strict=True):
            parent = parents[pi]
            z = parent.z.copy()
            if c == 0:
                assert fresh is not None
                experts = [*parent.experts, fresh]
                rows = np.append(parent.rows, fresh.row)
                chosen = fresh
            else:
                chosen = target[int(c)]
                experts, rows = parent.experts, parent.rows
                if chosen.row != c:  # a copy takes the old expert's place in this particle
                    old = self._row_expert[c]
                    assert old is not None
                    at = int(np.flatnonzero(rows == c)[0])
                    experts = experts.copy()
                    experts[at] = chosen
                    rows = rows.copy()
                    rows[at] = chosen.row
                    if W:
                        z[z == old.uid] = chosen.uid
            if W:
                z[slot] = chosen.uid
            survivors.append(_Particle(experts, rows, math.log(w), chosen.uid, z))
        self.particles_ = survivors
        # Experts no particle holds any more give their bank rows back.
        live = np.zeros(self.bank_.top, dtype=bool)
        for p in survivors:
            live[p.rows] = True
        before = np.zeros(self.bank_.top, dtype=bool)
        for p in parents:
            before[p.rows] = True
        dead = np.flatnonzero(before & ~live)
        if dead.size:
            self.bank_.release(dead)
            for j in dead:
                self._row_expert[j] = None

    # -- prediction ----------------------------------------------------------------------
    def best_particle(self) -> int:
        """Index of the highest-weight particle (the one prediction uses)."""
        return int(np.argmax([p.log_w for p in self.particles_]))

    def expert_probabilities(self, x: np.ndarray) -> np.ndarray:
        """Probability of each expert of the best particle being chosen to predict at ``x``:
        ∝ CRP weight × gate density (the new, empty expert is not a candidate)."""
        xv = self._check(x, self.in_dim, "x")
        return self._expert_probs(xv, self.particles_[self.best_particle()])

    def _expert_probs(self, x: np.ndarray, p: _Particle) -> np.ndarray:
        self._use_cache(x)
        sticky_uid = -1
        if self.config.sticky > 0 and self.last_predicted_ >= 0:
            sticky_uid = next((e.uid for e in p.experts if e.lineage == self.last_predicted_), -1)
        logit = self._crp_log(p, sticky_uid)[:-1] + self._gate_rows(x)[p.rows]
        prob = np.exp(logit - logit.max())
        return prob / prob.sum()

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        p = self.particles_[self.best_particle()]
        if not p.experts:
            return np.zeros(self.out_dim), 0.0
        prob = self._expert_probs(x, p)
        if self.config.choice == "mode":
            k = int(np.argmax(prob))
        else:
            # rng.choice(len(prob), p=prob) without its argument checks: the same draw.
            cdf = prob.cumsum()
            cdf /= cdf[-1]
            k = int(cdf.searchsorted(self.rng_.random(), side="right"))
        self.last_predicted_ = p.experts[k].lineage
        mean, var = self._predict_from(x, p, prob, k)
        # confidence_from_variance in scalar arithmetic.
        conf = (self.prior_var_ - var) / (self.prior_var_ - self.noise_)
        return mean.copy(), min(max(conf, 0.0), 1.0)

    def _predict_from(
        self, x: np.ndarray, p: _Particle, prob: np.ndarray, k: int
    ) -> tuple[np.ndarray, float]:
        """Mean and variance once expert ``k`` of ``p`` is chosen (``prob``: every expert's
        choice probability): its own, or its mode's (``blend``), or the pooled GP's where
        that may stand in for the mode (``pooled``)."""
        e = p.experts[k]
        if self.config.blend > 0 and len(prob) > 1:
            mean, var, anchor = self._blend(x, p, prob, k)
        else:
            (mean, var), anchor = self._gp_mean_var(x, e), e
        if self.pooled_ is not None:
            return self._pooled_or(x, mean, var, anchor)
        return mean, var

    def _blend(
        self, x: np.ndarray, p: _Particle, prob: np.ndarray, k: int
    ) -> tuple[np.ndarray, float, _Expert]:
        """:func:`output_gate.mode_blend` over the experts with a say at ``x`` (choice
        probability ≥ 10⁻³ of the largest, or the chosen one), and the expert anchoring it."""
        cand = np.flatnonzero((prob >= 1e-3 * prob.max()) | (np.arange(len(prob)) == k))
        mv = [self._gp_mean_var(x, p.experts[j]) for j in cand]
        means = np.array([m for m, _ in mv]).reshape(len(cand), self.out_dim)
        var = np.array([v for _, v in mv])
        mean, v, m = mode_blend(
            means, var, prob[cand], int(np.flatnonzero(cand == k)[0]), self.config.blend
        )
        return mean, v, p.experts[int(cand[m])]

    def _pooled_or(
        self, x: np.ndarray, mean: np.ndarray, var: float, anchor: _Expert
    ) -> tuple[np.ndarray, float]:
        """The pooled GP's prediction where it may stand in for the mode (``mean``, ``var``,
        anchored by ``anchor``; the config's ``pooled``), else the mode's."""
        assert self.pooled_ is not None and self.pooled_noise_ is not None
        cfg = self.config
        g_mean, g_var = self.pooled_.predict_mean_var(x)
        r = g_mean - mean
        if float(r @ r) > cfg.blend * cfg.blend * self.out_dim * var:
            return mean, var
        a0 = cfg.expert_noise
        pooled_scale = noise_scale(*self.pooled_noise_.at(x, self.pooled_.kernel_), a0)
        if pooled_scale > cfg.pooled * noise_scale(*self._noise_at(x, anchor), a0):
            return mean, var  # it averages what the experts tell apart: branches
        return g_mean, min(var, g_var)

    # -- Gibbs refinement (§4.2.3) -------------------------------------------------------
    def gibbs_refine(
        self,
        sweeps: int = 1,
        rng: np.random.Generator | None = None,
        all_particles: bool = False,
    ) -> int:
        """Re-sample the expert of stored points (idle-time batch inference, §4.2.3).

        Each sweep visits, in random order, every window point whose expert's points are all
        still in the window (only such experts can be rebuilt exactly), removes it from its
        gate (an exact downdate) and draws its expert from ∝ ``m_k · St(x | gate_k) ·
        N(y | SOGP_k(x))``, or a new expert ∝ ``α``. The SOGP term uses the experts as they
        were before the call; for the expert that held the point, its influence is divided
        out of the predictive Gaussian (the cavity of the Gaussian likelihood term), so a
        point is not scored by a model that has already seen it. Afterwards every expert
        whose membership changed is rebuilt (gates are already exact; SOGPs are replayed in
        arrival order, or extended for experts older than the window). Particle weights are
        left as they are (the move leaves the posterior invariant); the sticky bonus is not
        used here.

        Parameters
        ----------
        sweeps : int
            Passes over the movable points (``≥ 0``).
        rng : numpy.random.Generator, optional
            Source of randomness; defaults to the learner's own generator.
        all_particles : bool
            Refine every particle instead of only the highest-weight one.

        Returns
        -------
        int
            Number of points whose expert changed.
        """
        if int(sweeps) != sweeps or sweeps < 0:
            raise ValueError("sweeps must be a non-negative integer")
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy Generator")
        rng = self.rng_ if rng is None else rng
        if sweeps == 0 or self.win_t_.shape[0] == 0:
            return 0
        targets = range(len(self.particles_)) if all_particles else [self.best_particle()]
        moved = 0
        for pi in targets:
            moved += self._gibbs_particle(self.particles_[pi], int(sweeps), rng)
        self.version_ += 1
        self._rebuild_bank()
        return moved

    def _gibbs_particle(self, p: _Particle, sweeps: int, rng: np.random.Generator) -> int:
        valid = self.win_t_ >= 0
        by_uid = {e.uid: e for e in p.experts}
        in_window = Counter(int(u) for u in p.z[valid] if u >= 0)
        complete = {u for u, e in by_uid.items() if in_window.get(u, 0) == e.n}
        slots = np.flatnonzero(valid & np.isin(p.z, list(complete)))
        if slots.size == 0:
            return 0
        slots = slots[np.argsort(self.win_t_[slots])]  # arrival order
        X = self.win_X_[slots]
        Y = self.win_Y_[slots]
        start = p.z[slots].copy()

        # Working copies: gates change point by point; SOGPs stay as they were.
        keys: list[int] = list(by_uid)  # work index -> original uid (or -1 for new ones)
        gates = [by_uid[u].gate.copy() for u in keys]
        live: list[SOGP | None] = [None] * len(keys)  # SOGPs of experts opened here
        col = {u: i for i, u in enumerate(keys)}
        assign = np.array([col[int(u)] for u in start], dtype=np.int64)
        orig = assign.copy()
        n_orig = len(keys)
        y_cache: dict[tuple[int, int], float] = {}
        absorbed: dict[int, set[int]] = {}  # points each live SOGP (experts opened here) holds
        g = self.config.gate_power
        new_gate_lp = g * student_t_logpdf(X[:, None, :], [self.empty_gate_])[:, 0]
        zero = np.zeros(self.out_dim)
        new_y_lp = np.array([self._gauss_loglik(yv, zero, self.prior_var_) for yv in Y])
        log_alpha = math.log(self.config.alpha)
        y_bound = -0.5 * self.out_dim * (_LOG_2PI + math.log(self.noise_))
        cap = self.config.max_experts

        def y_term(i: int, k: int) -> float:
            """log N(y_i | SOGP_k(x_i)): fixed SOGPs (with the cavity for the expert that
            held the point) for the original experts, live ones for experts opened here."""
            if k >= n_orig:
                gp = live[k]
                assert gp is not None
                mean, var = gp.predict_mean_var(X[i])
                if i in absorbed[k]:  # the live SOGP has seen this point: divide it out
                    mean, var = self._cavity(Y[i], mean, var)
                return self._gauss_loglik(Y[i], mean, var)
            hit = y_cache.get((i, k))
            if hit is None:
                mean, var = by_uid[keys[k]].gp.predict_mean_var(X[i])
                if k == orig[i]:
                    mean, var = self._cavity(Y[i], mean, var)
                hit = self._gauss_loglik(Y[i], mean, var)
                y_cache[(i, k)] = hit
            return hit

        for _ in range(sweeps):
            for i in rng.permutation(len(slots)):
                try:
                    gates[assign[i]].remove(X[i])
                except ValueError:  # rounding broke the downdate: leave this point alone
                    continue
                counts = np.array([g.n for g in gates], dtype=float)
                alive = np.flatnonzero(counts > 0)
                lp = np.log(counts[alive]) + g * student_t_logpdf(X[i], [gates[k] for k in alive])
                new_lp = log_alpha + new_gate_lp[i] + new_y_lp[i]
                if cap is not None and len(alive) >= cap:
                    new_lp = -np.inf
                # As in inference: skip SOGP terms that cannot bring a candidate near the best.
                best = new_lp
                exact = np.full(len(alive), -np.inf)
                for j in np.argsort(-lp, kind="stable"):
                    if lp[j] + y_bound < best - self.config.prune:
                        break
                    exact[j] = lp[j] + y_term(int(i), int(alive[j]))
                    best = max(best, exact[j])
                lp = np.append(exact, new_lp)
                prob = np.exp(lp - lp.max())
                pick = int(rng.choice(len(prob), p=prob / prob.sum()))
                if pick == len(alive):
                    empty = [k for k in range(n_orig, len(gates)) if counts[k] == 0]
                    if empty:
                        k = empty[0]
                        gates[k] = NIWGate(self.prior_)
                    else:
                        k = len(gates)
                        gates.append(NIWGate(self.prior_))
                        live.append(None)
                    live[k] = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
                    absorbed[k] = set()
                else:
                    k = int(alive[pick])
                gates[k].add(X[i])
                if k >= n_orig and int(i) not in absorbed[k]:
                    gp = live[k]
                    assert gp is not None
                    gp._update(X[i], Y[i])
                    absorbed[k].add(int(i))
                assign[i] = k

        # Rebuild what changed and relabel the particle.
        moved = int(np.sum(assign != orig))
        if moved == 0:
            return 0
        experts: list[_Expert] = []
        relabel: dict[int, int] = {}  # work index -> uid in the refined particle
        for k in range(len(gates)):
            members = np.flatnonzero(assign == k)
            if k < len(keys):
                old = by_uid[keys[k]]
                before = np.flatnonzero(orig == k)
                if np.array_equal(members, before):
                    experts.append(old)
                    relabel[k] = old.uid
                    continue
                if gates[k].n == 0:
                    continue
                history: _Expert | None = None
                if keys[k] in complete and old.n == before.size:
                    gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
                    rows = members
                else:  # older than the window: keep its history, add the newcomers
                    gp = old.gp.copy()
                    rows = np.setdiff1d(members, before)
                    history = old
                for r in rows:
                    gp._update(X[r], Y[r])
                e = _Expert(self._new_uid(), old.lineage, gates[k], gp)
                self.finish_expert(e, X[rows], Y[rows], base=history)
            else:
                if members.size == 0:
                    continue
                gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
                for r in members:
                    gp._update(X[r], Y[r])
                uid = self._new_uid()
                e = _Expert(uid, uid, gates[k], gp)
                self.finish_expert(e, X[members], Y[members])
            experts.append(e)
            relabel[k] = e.uid
        # Experts with points outside the movable set keep them; rebuilt ones get new uids.
        for k, u in enumerate(keys):
            if k in relabel and relabel[k] != u:
                p.z[p.z == u] = relabel[k]
        p.z[slots] = [relabel[int(k)] for k in assign]
        p.experts = experts
        newest = int(np.argmax(np.where(valid, self.win_t_, -1)))
        if self.win_t_[newest] == self.n_seen_ - 1 and p.z[newest] >= 0:
            p.last = int(p.z[newest])
        elif p.last not in {e.uid for e in experts}:
            p.last = -1
        return moved

    def _cavity(self, y: np.ndarray, mean: np.ndarray, var: float) -> tuple[np.ndarray, float]:
        """Predictive at a point with that point's own Gaussian likelihood term divided out.

        ``var = σ0² + v`` where ``v`` is the latent variance after seeing ``y``; removing the
        term gives precision ``1/v − 1/σ0²`` and mean ``(m/v − y/σ0²)/precision``. Falls back
        to the GP prior when the SOGP's projections make that precision non-positive.
        """
        v = var - self.noise_
        prec = 1.0 / max(v, 1e-12) - 1.0 / self.noise_
        if prec <= 1e-9:
            return np.zeros_like(mean), self.prior_var_
        m = (mean / max(v, 1e-12) - y / self.noise_) / prec
        v_loo = min(1.0 / prec, 1.0)
        return m, v_loo + self.noise_

    # -- persistence ---------------------------------------------------------------------
    def _distinct_experts(self) -> list[_Expert]:
        seen: dict[int, _Expert] = {}
        for p in self.particles_:
            for e in p.experts:
                seen.setdefault(e.uid, e)
        return list(seen.values())

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        experts = self._distinct_experts()
        arrays: dict[str, np.ndarray] = {
            "win_X": self.win_X_,
            "win_Y": self.win_Y_,
            "win_t": self.win_t_,
            "expert_uid": np.array([e.uid for e in experts], dtype=np.int64),
            "expert_lineage": np.array([e.lineage for e in experts], dtype=np.int64),
            "gate_n": np.array([e.n for e in experts], dtype=np.int64),
            "gate_mu": np.array([e.gate.mu for e in experts]).reshape(-1, self.in_dim),
            "gate_chol": np.array([e.gate.chol for e in experts]).reshape(
                -1, self.in_dim, self.in_dim
            ),
            "particle_log_w": np.array([p.log_w for p in self.particles_]),
            "particle_last": np.array([p.last for p in self.particles_], dtype=np.int64),
            "particle_z": np.array([p.z for p in self.particles_], dtype=np.int64).reshape(
                len(self.particles_), -1
            ),
            "particle_experts": np.array(
                [e.uid for p in self.particles_ for e in p.experts], dtype=np.int64
            ),
            "particle_sizes": np.array([len(p.experts) for p in self.particles_], dtype=np.int64),
        }
        gp_meta = []
        for j, e in enumerate(experts):
            meta, arr = e.gp._state()
            gp_meta.append(meta)
            for name, a in arr.items():
                arrays[f"gp{j}_{name}"] = a
        arrays.update(extras_state(experts, self.output_gate_, self._anchors(), self.in_dim))
        meta_all = {
            "gp_meta": gp_meta,
            "next_uid": self.next_uid_,
            "last_predicted": self.last_predicted_,
            "rng": self.rng_.bit_generator.state,
        }
        if self.pooled_ is not None and self.pooled_noise_ is not None:
            meta_all["pooled_meta"], pooled = self.pooled_._state()
            arrays.update({f"pooledgp_{name}": a for name, a in pooled.items()})
            arrays.update(
                noise_state([self.pooled_noise_], self.config.noise_anchors, self.in_dim, "pooled")
            )
        return meta_all, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        try:
            self._restore(meta, arrays)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            self.reset()
            raise LearnerFormatError(f"ROGER state malformed: {exc}") from exc

    def _restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        D, W = self.in_dim, self.config.window
        win_X, win_Y, win_t = arrays["win_X"], arrays["win_Y"], arrays["win_t"]
        if win_X.shape != (W, D) or win_Y.shape != (W, self.out_dim) or win_t.shape != (W,):
            raise ValueError("window arrays have the wrong shape")
        uids = arrays["expert_uid"]
        if uids.ndim != 1 or uids.dtype.kind != "i" or len(set(uids.tolist())) != len(uids):
            raise ValueError("expert ids must be distinct integers")
        E = uids.shape[0]
        lineage = arrays["expert_lineage"]
        mu, chol, n = arrays["gate_mu"], arrays["gate_chol"], arrays["gate_n"]
        if mu.shape != (E, D) or chol.shape != (E, D, D) or n.shape != (E,) or np.any(n < 0):
            raise ValueError("gate arrays have the wrong shape")
        if lineage.shape != (E,) or lineage.dtype.kind != "i" or n.dtype.kind != "i":
            raise ValueError("expert arrays have the wrong shape or type")
        for a in (win_X, win_Y, mu, chol):
            if not np.all(np.isfinite(a)):
                raise ValueError("non-finite values in the state")
        if np.any(np.diagonal(chol, axis1=1, axis2=2) <= 0):
            raise ValueError("gate factors are not positive definite")
        gp_meta = meta["gp_meta"]
        if len(gp_meta) != E:
            raise ValueError("expert count mismatch")
        experts: dict[int, _Expert] = {}
        for j in range(E):
            gate = NIWGate(self.prior_)
            gate.n = int(n[j])
            gate.mu = mu[j].astype(float)
            gate.set_factor(np.tril(chol[j]).astype(float))
            gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
            prefix = f"gp{j}_"
            gp._set_state(
                gp_meta[j],
                {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)},
            )
            experts[int(uids[j])] = _Expert(int(uids[j]), int(lineage[j]), gate, gp)
        restore_extras(
            list(experts.values()), arrays, self.output_gate_, self._anchors(), self.in_dim
        )
        log_w = arrays["particle_log_w"]
        sizes = arrays["particle_sizes"]
        flat = arrays["particle_experts"]
        z_all = arrays["particle_z"]
        last = arrays["particle_last"]
        P = log_w.shape[0]
        if not 1 <= P <= self.config.particles or sizes.shape != (P,) or z_all.shape != (P, W):
            raise ValueError("particle arrays have the wrong shape")
        if last.shape != (P,) or flat.ndim != 1 or int(sizes.sum()) != flat.shape[0]:
            raise ValueError("particle arrays are inconsistent")
        if not np.all(np.isfinite(log_w)) or abs(float(np.exp(log_w).sum()) - 1.0) > 1e-6:
            raise ValueError("particle weights must be finite and sum to 1")
        for a in (sizes, flat, z_all, last, win_t):
            if a.dtype.kind != "i":
                raise ValueError("index arrays must be integers")
        if not set(z_all.ravel().tolist()) <= set(uids.tolist()) | {-1}:
            raise ValueError("window labels name unknown experts")
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        particles = [
            _Particle(
                [experts[int(u)] for u in flat[offsets[i] : offsets[i + 1]]],
                np.zeros(0, np.int64),  # rows: given by _rebuild_bank below
                float(log_w[i]),
                int(last[i]),
                z_all[i].astype(np.int64),
            )
            for i in range(P)
        ]
        pooled, pooled_noise = None, None
        if self.config.pooled > 0:
            pooled = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
            pooled._set_state(
                meta["pooled_meta"],
                {k[len("pooledgp_") :]: v for k, v in arrays.items() if k.startswith("pooledgp_")},
            )
            (pooled_noise,) = restore_noise(arrays, 1, self.config.noise_anchors, D, "pooled")
        rng = np.random.default_rng()
        rng.bit_generator.state = meta["rng"]
        next_uid = int(meta["next_uid"])
        if E and next_uid <= int(uids.max()):
            raise ValueError("uid counter behind the experts")
        self.win_X_ = win_X.astype(float)
        self.win_Y_ = win_Y.astype(float)
        self.win_t_ = win_t.astype(np.int64)
        self.particles_ = particles
        self.pooled_, self.pooled_noise_ = pooled, pooled_noise
        self.rng_ = rng
        self.next_uid_ = next_uid
        self.last_predicted_ = int(meta["last_predicted"])
        self.version_ += 1
        self._rebuild_bank()

    # -- dashboard -----------------------------------------------------------------------
    def memory_bytes(self) -> int:
        """Bytes of learned state: every distinct expert once, plus window and labels."""
        total = sum(e.nbytes() for e in self._distinct_experts())
        total += self.win_X_.nbytes + self.win_Y_.nbytes + self.win_t_.nbytes
        total += sum(p.z.nbytes for p in self.particles_)
        if self.pooled_ is not None and self.pooled_noise_ is not None:
            total += self.pooled_.nbytes + self.pooled_noise_.X.nbytes + self.pooled_noise_.Z.nbytes
        return int(total)

    def introspect(self) -> dict[str, Any]:
        best = self.particles_[self.best_particle()]
        return {
            "points_seen": self.n_seen_,
            "memory_bytes": self.memory_bytes(),
            "experts_per_particle": [len(p.experts) for p in self.particles_],
            "particle_weights": [math.exp(p.log_w) for p in self.particles_],
            "distinct_experts": len(self._distinct_experts()),
            "best_particle": self.best_particle(),
            "points_per_expert": [e.n for e in best.experts],
            "basis_vectors": [e.gp.size for e in best.experts],
        }


__all__ = ["ROGER", "ROGERConfig"]
