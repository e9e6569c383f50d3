"""ROGER's tick as it was before the optimisation (bench baseline).

A verbatim copy of ``backend/learners/roger.py``'s learner and of the NIW gate code it used
(``backend/learners/niw.py``), at the commit before the tick was optimised: per-tick Python
loops over every (particle, expert) pair to list the distinct experts, build the candidates,
count holders and rebuild each survivor's expert list; the gates of a tick stacked afresh and
scored by a forward substitution looping over the input dimension; each gate update by the
column loop of :func:`cholupdate`; the prediction's draw through ``rng.choice``; and experts
that are :class:`bench.sogp_reference.ReferenceSOGP` (the pre-optimisation SOGP). Same model,
configuration and saved-state format as :class:`backend.learners.roger.ROGER`, so
``bench.roger_experts`` loads the optimised learner's state into it and times both on the
same ticks.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.special import gammaln

from backend.learners.base import Learner, LearnerFormatError, confidence_from_variance
from backend.learners.kernels import RBF
from backend.learners.niw import NIWPrior
from backend.learners.resampling import resample
from backend.learners.roger import ROGERConfig
from backend.learners.sogp import SOGPConfig
from bench.sogp_reference import ReferenceSOGP as SOGP  # noqa: N814 (the code below, verbatim)

_LOG_2PI = math.log(2.0 * math.pi)
_NEW = -1  # choice code of "open a new expert"


# -- the NIW gate code of that commit ----------------------------------------------------------
class NIWGate:
    """Sufficient statistics of one expert's input Gaussian under a :class:`NIWPrior`.

    Attributes
    ----------
    n : int
        Points absorbed.
    mu : ndarray, shape (D,)
        Posterior location ``μ_n``.
    chol : ndarray, shape (D, D)
        Lower Cholesky factor of ``Λ_n``.
    logdet : float
        ``log |Λ_n|``, kept in step with ``chol``.
    """

    __slots__ = ("chol", "logdet", "mu", "n", "prior")

    def __init__(self, prior: NIWPrior) -> None:
        self.prior = prior
        self.n = 0
        self.mu = prior.mu0.copy()
        self.chol = prior.chol0.copy()
        self.logdet = prior.logdet0

    @property
    def kappa(self) -> float:
        return self.prior.kappa0 + self.n

    @property
    def nu(self) -> float:
        return self.prior.nu0 + self.n

    @property
    def scale_matrix(self) -> np.ndarray:
        """``Λ_n`` (reconstructed from the factor; for inspection and tests)."""
        return self.chol @ self.chol.T

    def copy(self) -> NIWGate:
        g = NIWGate.__new__(NIWGate)
        g.prior = self.prior
        g.n = self.n
        g.mu = self.mu.copy()
        g.chol = self.chol.copy()
        g.logdet = self.logdet
        return g

    def add(self, x: np.ndarray) -> None:
        """Absorb one input (rank-one update of ``L``)."""
        kappa = self.kappa
        d = x - self.mu
        cholupdate(self.chol, np.sqrt(kappa / (kappa + 1.0)) * d)
        self.mu = self.mu + d / (kappa + 1.0)
        self.n += 1
        self.logdet = 2.0 * float(np.sum(np.log(np.diag(self.chol))))

    def remove(self, x: np.ndarray) -> None:
        """Forget one previously absorbed input (rank-one downdate of ``L``).

        Raises
        ------
        ValueError
            If the gate is empty, or the downdate would leave ``Λ_n`` not positive definite
            (``x`` was not one of the absorbed points).
        """
        if self.n == 0:
            raise ValueError("cannot remove a point from an empty gate")
        kappa = self.kappa  # κ after the point, κ − 1 before it
        d = x - self.mu
        work = self.chol.copy()
        cholupdate(work, np.sqrt(kappa / (kappa - 1.0)) * d, downdate=True)
        self.chol = work
        self.mu = (kappa * self.mu - x) / (kappa - 1.0)
        self.n -= 1
        self.logdet = 2.0 * float(np.sum(np.log(np.diag(self.chol))))

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Posterior predictive log density of one input ``(D,)`` or of rows ``(M, D)``."""
        X = np.atleast_2d(x)
        out = student_t_logpdf(X[:, None, :], [self])[:, 0]
        return out if np.ndim(x) > 1 else out[0]


def add_point(gates: Sequence[NIWGate], x: np.ndarray) -> None:
    """Absorb the same input into several distinct gates with one batched factor update.

    Equivalent to ``g.add(x)`` for each gate, at the cost of a single :func:`cholupdate`
    pass (ROGER updates up to one gate per surviving particle every tick).
    """
    if len(gates) == 0:
        return
    if len({id(g) for g in gates}) != len(gates):
        raise ValueError("add_point needs distinct gates")
    kappa = np.fromiter((g.kappa for g in gates), dtype=float, count=len(gates))
    d = x[None, :] - np.stack([g.mu for g in gates])
    L = np.stack([g.chol for g in gates])
    cholupdate(L, np.sqrt(kappa / (kappa + 1.0))[:, None] * d)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    for i, g in enumerate(gates):
        g.chol = L[i]
        g.mu = g.mu + d[i] / (kappa[i] + 1.0)
        g.n += 1
        g.logdet = float(logdet[i])


def cholupdate(L: np.ndarray, v: np.ndarray, downdate: bool = False) -> None:
    """Rank-one update (``LLᵀ + vvᵀ``) or downdate (``LLᵀ − vvᵀ``) of lower factors, in place.

    ``L`` is ``(D, D)`` with ``v`` ``(D,)``, or a batch ``(G, D, D)`` with ``v`` ``(G, D)``:
    the batch is updated together, one column at a time, so many gates cost one loop over
    ``D``. ``v`` is not modified. O(D²) per factor.

    Raises
    ------
    ValueError
        If a downdate would make the matrix not positive definite (``L`` is then unchanged).
    """
    single = L.ndim == 2
    Lb = L[None] if single else L
    w = np.array(v, dtype=float, copy=True).reshape(Lb.shape[0], Lb.shape[1])
    sign = -1.0 if downdate else 1.0
    work = Lb.copy() if downdate else Lb
    D = Lb.shape[1]
    for k in range(D):
        lkk = work[:, k, k]
        r2 = lkk * lkk + sign * w[:, k] * w[:, k]
        if downdate and np.any(r2 <= 0.0):
            raise ValueError("downdate would make the scale matrix not positive definite")
        r = np.sqrt(r2)
        c = r / lkk
        s = w[:, k] / lkk
        work[:, k, k] = r
        if k + 1 < D:
            col = (work[:, k + 1 :, k] + sign * s[:, None] * w[:, k + 1 :]) / c[:, None]
            w[:, k + 1 :] = c[:, None] * w[:, k + 1 :] - s[:, None] * col
            work[:, k + 1 :, k] = col
    if downdate:
        Lb[...] = work


def student_t_logpdf(X: np.ndarray, gates: Sequence[NIWGate]) -> np.ndarray:
    """Posterior predictive log densities of inputs under many gates at once.

    Parameters
    ----------
    X : ndarray, shape (D,), (G, D) or (M, G, D)
        Inputs; broadcast against the ``G`` gates (a ``(D,)`` input is scored by every gate).
    gates : sequence of NIWGate
        ``G`` gates sharing one prior's dimension.

    Returns
    -------
    ndarray, shape (G,) or (M, G)
        ``log St(x; ν_n − D + 1, μ_n, Λ_n(κ_n + 1)/(κ_n(ν_n − D + 1)))`` per gate.
    """
    G = len(gates)
    if G == 0:
        return np.zeros((*np.shape(X)[:-2], 0)) if np.ndim(X) == 3 else np.zeros(0)
    prior = gates[0].prior
    D = prior.dim
    n = np.fromiter((g.n for g in gates), dtype=float, count=G)
    logdet = np.fromiter((g.logdet for g in gates), dtype=float, count=G)
    mu = np.stack([g.mu for g in gates])
    L = np.stack([g.chol for g in gates])
    kappa = prior.kappa0 + n
    dof = prior.nu0 + n - D + 1.0
    resid = np.asarray(X, dtype=float) - mu  # (..., G, D)
    # Forward substitution L z = resid, vectorised over gates (and inputs): one pass over D.
    z = np.empty_like(resid)
    for i in range(D):
        acc = resid[..., i]
        if i:
            acc = acc - np.einsum("gj,...gj->...g", L[:, i, :i], z[..., :i])
        z[..., i] = acc / L[:, i, i]
    maha_lambda = np.einsum("...d,...d->...", z, z)
    # Scale B = Λ (κ+1)/(κ dof):  (x−μ)ᵀB⁻¹(x−μ) = κ dof/(κ+1) · ‖L⁻¹(x−μ)‖².
    ratio = (kappa + 1.0) / (kappa * dof)
    maha = maha_lambda / (ratio * dof)
    logdet_b = logdet + D * np.log(ratio)
    const = gammaln(0.5 * (dof + D)) - gammaln(0.5 * dof) - 0.5 * D * np.log(dof * np.pi)
    return const - 0.5 * logdet_b - 0.5 * (dof + D) * np.log1p(maha)


# -- the ROGER learner of that commit --------------------------------------------------------
class _Expert:
    """One gate + SOGP, shared by reference between particles (copied on write)."""

    __slots__ = ("gate", "gp", "lineage", "uid")

    def __init__(self, uid: int, lineage: int, gate: NIWGate, gp: SOGP) -> None:
        self.uid = uid
        self.lineage = lineage  # kept by copies: "the same expert" across copy-on-write
        self.gate = gate
        self.gp = gp

    @property
    def n(self) -> int:
        return self.gate.n

    def nbytes(self) -> int:
        gp = self.gp
        arrays = (gp.C_, gp.Q_, gp.alpha_, gp.BV_, self.gate.mu, self.gate.chol)
        return int(sum(a.nbytes for a in arrays))


class _Particle:
    """One hypothesis of the partition: its experts, weight, last expert and window labels."""

    __slots__ = ("experts", "last", "log_w", "z")

    def __init__(self, experts: list[_Expert], log_w: float, last: int, z: np.ndarray) -> None:
        self.experts = experts
        self.log_w = log_w
        self.last = last  # uid of the expert that absorbed the previous point, -1 if none
        self.z = z  # uid of the expert holding each window slot, -1 if none


class ReferenceROGER(Learner):
    """ROGER as it was before the optimisation (see the module docstring)."""

    kind = "roger_reference"  # not registered: a bench baseline only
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
        self.rng_ = np.random.default_rng(self.seed)
        self.next_uid_ = 0
        W = int(cfg.window)
        self.win_X_ = np.zeros((W, D))
        self.win_Y_ = np.zeros((W, self.out_dim))
        self.win_t_ = np.full(W, -1, dtype=np.int64)  # arrival index of each slot, -1 empty
        self.particles_: list[_Particle] = [_Particle([], 0.0, -1, np.full(W, -1, np.int64))]
        self.last_predicted_ = -1  # lineage of the expert used by the previous prediction
        self.version_ = 0
        self._clear_cache()
        self.n_seen_ = 0

    def _clear_cache(self) -> None:
        self._cache_key: tuple[bytes, int] | None = None
        self._cache_gate: dict[int, float] = {}
        self._cache_gp: dict[int, tuple[np.ndarray, float]] = {}

    def _new_uid(self) -> int:
        uid = self.next_uid_
        self.next_uid_ += 1
        return uid

    def _new_expert(self) -> _Expert:
        uid = self._new_uid()
        gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
        return _Expert(uid, uid, NIWGate(self.prior_), gp)

    def _copy_expert(self, e: _Expert) -> _Expert:
        return _Expert(self._new_uid(), e.lineage, e.gate.copy(), e.gp.copy())

    # -- per-tick evaluation cache -------------------------------------------------------
    def _use_cache(self, x: np.ndarray) -> None:
        key = (x.tobytes(), self.version_)
        if key != self._cache_key:
            self._clear_cache()
            self._cache_key = key

    def _gate_logpdf(self, x: np.ndarray, experts: list[_Expert]) -> np.ndarray:
        """Gate log densities of ``x`` for ``experts``, each distinct expert computed once."""
        missing = [e for e in experts if e.uid not in self._cache_gate]
        if missing:
            lp = self.config.gate_power * student_t_logpdf(x, [e.gate for e in missing])
            for e, v in zip(missing, lp, strict=True):
                self._cache_gate[e.uid] = float(v)
        return np.fromiter((self._cache_gate[e.uid] for e in experts), float, len(experts))

    def _gp_mean_var(self, x: np.ndarray, e: _Expert) -> tuple[np.ndarray, float]:
        hit = self._cache_gp.get(e.uid)
        if hit is None:
            hit = e.gp.predict_mean_var(x)
            self._cache_gp[e.uid] = hit
        return hit

    def _gauss_loglik(self, y: np.ndarray, mean: np.ndarray, var: float) -> float:
        r = y - mean
        return -0.5 * (len(r) * (_LOG_2PI + math.log(var)) + float(r @ r) / var)

    # -- inference -----------------------------------------------------------------------
    def _crp_log(self, p: _Particle, sticky_uid: int) -> np.ndarray:
        """log CRP prior of each expert of ``p`` and (last entry) of a new expert."""
        s = self.config.sticky
        counts = np.fromiter((e.n for e in p.experts), float, len(p.experts))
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

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        self._use_cache(x)
        particles = self.particles_
        # Distinct experts over all particles, and each particle's candidates.
        index: dict[int, int] = {}
        distinct: list[_Expert] = []
        for p in particles:
            for e in p.experts:
                if e.uid not in index:
                    index[e.uid] = len(distinct)
                    distinct.append(e)
        gate_lp = self._gate_logpdf(x, distinct)
        new_gate_lp = self.config.gate_power * float(student_t_logpdf(x, [self.empty_gate_])[0])
        new_y_lp = self._gauss_loglik(y, np.zeros(self.out_dim), self.prior_var_)

        cand_parent: list[int] = []
        cand_expert: list[int] = []  # index into ``distinct``, or _NEW
        partial: list[np.ndarray] = []
        cap = self.config.max_experts
        for pi, p in enumerate(particles):
            crp = self._crp_log(p, p.last)
            idx = [index[e.uid] for e in p.experts]
            part = p.log_w + crp
            part[:-1] += gate_lp[idx]
            part[-1] += new_gate_lp + new_y_lp
            if cap is not None and len(idx) >= cap:
                part[-1] = -np.inf
            partial.append(part)
            cand_parent.extend([pi] * (len(idx) + 1))
            cand_expert.extend([*idx, _NEW])
        lw = np.concatenate(partial)
        c_exp = np.asarray(cand_expert, dtype=np.int64)
        c_par = np.asarray(cand_parent, dtype=np.int64)

        # Exact SOGP likelihoods only where they can matter (bound: var ≥ σ0²).
        existing = c_exp >= 0
        y_bound = -0.5 * self.out_dim * (_LOG_2PI + math.log(self.noise_))
        if existing.any():
            best = lw[~existing].max()
            bound = np.full(len(distinct), -np.inf)
            np.maximum.at(bound, c_exp[existing], lw[existing] + y_bound)
            y_lp = np.full(len(distinct), -np.inf)
            for j in np.argsort(-bound, kind="stable"):
                if bound[j] < best - self.config.prune:
                    break
                mean, var = self._gp_mean_var(x, distinct[j])
                y_lp[j] = self._gauss_loglik(y, mean, var)
                best = max(best, bound[j] - y_bound + y_lp[j])
            lw[existing] += y_lp[c_exp[existing]]

        keep, new_w = resample(lw, self.config.particles, self.rng_)
        self._apply(x, y, particles, distinct, c_par[keep], c_exp[keep], new_w)
        self.version_ += 1

    def _apply(
        self,
        x: np.ndarray,
        y: np.ndarray,
        parents: list[_Particle],
        distinct: list[_Expert],
        c_par: np.ndarray,
        c_exp: np.ndarray,
        weights: np.ndarray,
    ) -> None:
        """Build the surviving particles and let each chosen expert absorb ``(x, y)``."""
        holders: Counter[int] = Counter()
        for pi in c_par:
            holders.update(e.uid for e in parents[pi].experts)
        updaters = Counter(int(c) for c in c_exp if c != _NEW)
        target: dict[int, _Expert] = {}  # old uid -> expert that absorbs the point
        for j, count in updaters.items():
            e = distinct[j]
            target[e.uid] = e if count == holders[e.uid] else self._copy_expert(e)
        fresh = self._new_expert() if np.any(c_exp == _NEW) else None
        absorbing = list(target.values()) + ([fresh] if fresh is not None else [])
        add_point([e.gate for e in absorbing], x)
        for e in absorbing:
            e.gp._update(x, y)

        W = self.win_t_.shape[0]
        slot = self.n_seen_ % W if W else -1
        if W:
            self.win_X_[slot] = x
            self.win_Y_[slot] = y
            self.win_t_[slot] = self.n_seen_
        survivors: list[_Particle] = []
        for pi, c, w in zip(c_par, c_exp, weights, strict=True):
            parent = parents[pi]
            z = parent.z.copy()
            if c == _NEW:
                assert fresh is not None
                experts = [*parent.experts, fresh]
                chosen = fresh
            else:
                old = distinct[c]
                chosen = target[old.uid]
                experts = [chosen if e.uid == old.uid else e for e in parent.experts]
                if chosen is not old and W:
                    z[z == old.uid] = chosen.uid
            if W:
                z[slot] = chosen.uid
            survivors.append(_Particle(experts, math.log(w), chosen.uid, z))
        self.particles_ = survivors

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
        logit = self._crp_log(p, sticky_uid)[:-1] + self._gate_logpdf(x, p.experts)
        prob = np.exp(logit - logit.max())
        return prob / prob.sum()

    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        p = self.particles_[self.best_particle()]
        if not p.experts:
            return np.zeros(self.out_dim), 0.0
        prob = self._expert_probs(x, p)
        e = p.experts[int(self.rng_.choice(len(prob), p=prob))]
        self.last_predicted_ = e.lineage
        mean, var = self._gp_mean_var(x, e)
        conf = confidence_from_variance(var, self.noise_, self.prior_var_)
        return mean.copy(), float(conf)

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
        self._clear_cache()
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
                if keys[k] in complete and old.n == before.size:
                    gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
                    rows = members
                else:  # older than the window: keep its history, add the newcomers
                    gp = old.gp.copy()
                    rows = np.setdiff1d(members, before)
                for r in rows:
                    gp._update(X[r], Y[r])
                e = _Expert(self._new_uid(), old.lineage, gates[k], gp)
            else:
                if members.size == 0:
                    continue
                gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
                for r in members:
                    gp._update(X[r], Y[r])
                uid = self._new_uid()
                e = _Expert(uid, uid, gates[k], gp)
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
        meta_all = {
            "gp_meta": gp_meta,
            "next_uid": self.next_uid_,
            "last_predicted": self.last_predicted_,
            "rng": self.rng_.bit_generator.state,
        }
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
            gate.chol = np.tril(chol[j]).astype(float)
            gate.logdet = 2.0 * float(np.sum(np.log(np.diag(gate.chol))))
            gp = SOGP(self.in_dim, self.out_dim, self.gp_config_, seed=None)
            prefix = f"gp{j}_"
            gp._set_state(
                gp_meta[j],
                {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)},
            )
            experts[int(uids[j])] = _Expert(int(uids[j]), int(lineage[j]), gate, gp)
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
                float(log_w[i]),
                int(last[i]),
                z_all[i].astype(np.int64),
            )
            for i in range(P)
        ]
        rng = np.random.default_rng()
        rng.bit_generator.state = meta["rng"]
        next_uid = int(meta["next_uid"])
        if E and next_uid <= int(uids.max()):
            raise ValueError("uid counter behind the experts")
        self.win_X_ = win_X.astype(float)
        self.win_Y_ = win_Y.astype(float)
        self.win_t_ = win_t.astype(np.int64)
        self.particles_ = particles
        self.rng_ = rng
        self.next_uid_ = next_uid
        self.last_predicted_ = int(meta["last_predicted"])
        self.version_ += 1
        self._clear_cache()

    # -- dashboard -----------------------------------------------------------------------
    def memory_bytes(self) -> int:
        """Bytes of learned state: every distinct expert once, plus window and labels."""
        total = sum(e.nbytes() for e in self._distinct_experts())
        total += self.win_X_.nbytes + self.win_Y_.nbytes + self.win_t_.nbytes
        total += sum(p.z.nbytes for p in self.particles_)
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
