"""The SOGP tick as it was before the single-pass optimisation (bench baseline).

A verbatim copy of ``backend/learners/sogp.py``'s learner at the commit before the tick was
optimised: ``C`` and ``Q`` as two full Fortran-ordered buffers, every rank-one term its own
``dger`` pass (six passes over C and Q when an append is followed by a deletion), the kernel
vector and ``C k`` computed again by the update after the prediction at the same input,
periodic re-symmetrisation, and the confidence through numpy. Same model and same saved
state format as :class:`backend.learners.sogp.SOGP`, so either can load the other's state
(:func:`from_state`): ``bench.learners`` times both from the same point of the same stream,
and ``tests/test_sogp.py`` checks that the two agree to rounding.
"""

from __future__ import annotations

import math
from typing import Any, Self

import numpy as np
from scipy.linalg.blas import dger

from backend.learners.base import Learner, LearnerFormatError, confidence_from_variance
from backend.learners.kernels import RBF
from backend.learners.sogp import SOGPConfig

_LOG_2PI = math.log(2.0 * math.pi)
_TINY = 1e-300
_SYMMETRISE_EVERY = 256
_MIN_CAP = 8
_GAMMA_ROUNDING = 16 * np.finfo(float).eps


def from_state(learner: Learner, cls: type[Learner]) -> Learner:
    """A ``cls`` learner holding ``learner``'s state (the SOGP state format is shared)."""
    new = cls(learner.in_dim, learner.out_dim, learner.config, learner.seed)
    new._set_state(*learner._state())
    new.n_seen_ = learner.n_seen_
    return new


class ReferenceSOGP(Learner):
    """SOGP as it was before the optimisation (see the module docstring)."""

    kind = "sogp_reference"  # not registered: a bench baseline only
    Config = SOGPConfig
    config: SOGPConfig

    # -- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        cfg = self.config
        self.kernel_ = RBF(cfg.w, self.in_dim)
        self.noise_ = float(cfg.noise)
        self.k_star_ = self.kernel_.k_star
        self.capacity_ = int(cfg.capacity)
        self.n_ = 0
        self.ticks_ = 0  # rank-one update rounds since creation, for periodic symmetrising
        self.deletions_ = 0
        self._allocate(min(self.capacity_ + 1, _MIN_CAP))
        self.n_seen_ = 0

    def _allocate(self, cap: int) -> None:
        """Fresh zero buffers of capacity ``cap`` holding the current used block."""
        n = self.n_
        C = np.zeros((cap, cap), order="F")
        Q = np.zeros((cap, cap), order="F")
        alpha = np.zeros((cap, self.out_dim), order="F")
        BV = np.zeros((cap, self.in_dim))
        if n:
            C[:n, :n] = self.C_[:n, :n]
            Q[:n, :n] = self.Q_[:n, :n]
            alpha[:n] = self.alpha_[:n]
            BV[:n] = self.BV_[:n]
        self.C_, self.Q_, self.alpha_, self.BV_ = C, Q, alpha, BV

    def _reserve(self, m: int) -> None:
        cap = self.C_.shape[0]
        if m > cap:
            self._allocate(min(self.capacity_ + 1, max(m, cap + cap // 2, _MIN_CAP)))

    @property
    def size(self) -> int:
        """Number of basis vectors |BV|."""
        return self.n_

    # -- the fast interface ROGER uses ---------------------------------------------------
    def predict_mean_var(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Predictive mean ``kᵀα`` (shape ``(out_dim,)``) and variance ``σ0² + k* + kᵀCk`` of
        the target at an already validated input ``x`` (1-D float array of ``in_dim``).

        An empty SOGP returns the GP prior: mean 0, variance ``k* + σ0²``."""
        n = self.n_
        if n == 0:
            return np.zeros(self.out_dim), self.k_star_ + self.noise_
        k = self.kernel_.vector(self.BV_[:n], x)
        mean = k @ self.alpha_[:n]
        s2 = self.k_star_ + float(k @ (self.C_[:n, :n] @ k))
        return mean, self.noise_ + max(s2, 0.0)

    def log_likelihood(self, x: np.ndarray, y: np.ndarray) -> float:
        """Log density of the validated target ``y`` under the predictive Gaussian at ``x``
        (independent output dimensions sharing one variance)."""
        mean, var = self.predict_mean_var(x)
        r = y - mean
        return -0.5 * (len(r) * (_LOG_2PI + math.log(var)) + float(r @ r) / var)

    def copy(self) -> Self:
        """An independent copy holding only the used part of the buffers (plus a little
        headroom), for copy-on-write sharing (ROGER)."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)  # scalars, config and the immutable kernel
        n = self.n_
        cap = min(self.C_.shape[0], max(_MIN_CAP, n + 1 + n // 4))
        new.C_ = np.zeros((cap, cap), order="F")
        new.Q_ = np.zeros((cap, cap), order="F")
        new.alpha_ = np.zeros((cap, self.out_dim), order="F")
        new.BV_ = np.zeros((cap, self.in_dim))
        if n:
            new.C_[:n, :n] = self.C_[:n, :n]
            new.Q_[:n, :n] = self.Q_[:n, :n]
            new.alpha_[:n] = self.alpha_[:n]
            new.BV_[:n] = self.BV_[:n]
        return new

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        """Absorb one validated pair (SPEC §5): project onto BV if ``x`` is not novel, else
        append it, then delete the least informative BV while |BV| > β."""
        n = self.n_
        kstar = self.k_star_
        if n:
            k = self.kernel_.vector(self.BV_[:n], x)
            Ck = self.C_[:n, :n] @ k
            e_hat = self.Q_[:n, :n] @ k
            m = k @ self.alpha_[:n]
            s2 = max(kstar + float(k @ Ck), 0.0)
            gamma = kstar - float(k @ e_hat)
        else:
            k = Ck = e_hat = np.zeros(0)
            m = np.zeros(self.out_dim)
            s2 = kstar
            gamma = kstar
        r = -1.0 / (self.noise_ + s2)
        q = -r * (y - m)

        tol = self.config.tolerance * kstar
        if gamma < max(tol, self._gamma_rounding(k)):
            # Not novel: fold the point into the existing BV (the posterior moves within
            # their span). γ ≥ 0 up to rounding, so η ≈ 1 and is guarded away from 0.
            gamma = max(gamma, 0.0)
            eta = 1.0 / (1.0 + gamma * r)
            cap = self.C_.shape[0]
            s_hat = np.zeros(cap)
            s_hat[:n] = Ck + e_hat
            self.alpha_ = dger(eta, s_hat, q, a=self.alpha_, overwrite_a=1)
            self.C_ = dger(r * eta, s_hat, s_hat, a=self.C_, overwrite_a=1)
        else:
            redundant = self._made_redundant(e_hat, gamma, tol)
            self._reserve(n + 1)
            cap = self.C_.shape[0]
            s = np.zeros(cap)
            s[:n] = Ck
            s[n] = 1.0
            e = np.zeros(cap)
            e[:n] = e_hat
            e[n] = -1.0
            # Row/column n are zero (padding), so [α; 0], [C 0; 0 0] and [Q 0; 0 0] are the
            # buffers as they stand.
            self.alpha_ = dger(1.0, s, q, a=self.alpha_, overwrite_a=1)
            self.C_ = dger(r, s, s, a=self.C_, overwrite_a=1)
            self.Q_ = dger(1.0 / gamma, e, e, a=self.Q_, overwrite_a=1)
            self.BV_[n] = x
            self.n_ = n + 1
            if redundant >= 0:
                self._delete(redundant)
            while self.n_ > self.capacity_:
                self._delete(self._deletion_index())

        self.ticks_ += 1
        if self.ticks_ % _SYMMETRISE_EVERY == 0:
            self._symmetrise()

    def _gamma_rounding(self, k: np.ndarray) -> float:
        """Bound on the rounding error of ``γ = k* − kᵀQk``.

        With a smooth kernel and dense inputs (low-D streams) the Gram matrix of BV gets so
        ill-conditioned that ``kᵀQk`` carries an absolute error above the novelty tolerance.
        Admitting a point on such a γ puts a wrong ``1/γ`` into Q, after which γ goes
        negative for genuinely novel inputs and the projection updates of C diverge. So a
        point counts as novel only if γ is clearly above this bound. RBF kernel values are
        positive and ``max |Q_ij| = max_i Q_ii`` for a positive definite Q, so
        ``|k|ᵀ|Q||k| ≤ max_i Q_ii (Σ k)²``."""
        n = self.n_
        if n == 0:
            return 0.0
        q_max = float(np.diagonal(self.Q_)[:n].max())
        ksum = float(k.sum())
        return _GAMMA_ROUNDING * q_max * ksum * ksum

    def _made_redundant(self, e_hat: np.ndarray, gamma: float, tol: float) -> int:
        """The basis vector that appending the point would leave with a leave-one-out
        residual below ``tol`` (the most redundant one), or -1.

        ``1 / Q_ii`` is the residual of BV i given all the others, and appending changes
        ``Q_ii`` to ``Q_ii + ê_i² / γ``. Holding every BV to the novelty tolerance (not only
        the newcomer) bounds ``max Q_ii ≤ 1 / tol``, hence the conditioning of the Gram
        matrix, which double precision otherwise loses on dense low-D streams. The
        redundant BV is deleted (its information folded into the rest) rather than the
        newcomer refused, so that a stream moving steadily through input space (a sorted
        or smooth trajectory) keeps its frontier covered."""
        n = self.n_
        if n == 0:
            return -1
        q_new = np.diagonal(self.Q_)[:n] + e_hat * e_hat / gamma
        j = int(np.argmax(q_new))
        return j if q_new[j] * tol > 1.0 else -1

    # -- sparsification ------------------------------------------------------------------
    def deletion_scores(self) -> np.ndarray:
        """Score ε_i = ‖α_i‖² / (Q_ii + C_ii) of each BV: the loss from removing it (the
        lowest is deleted first). This is the form in the thesis author's code; the thesis
        text prints a shorter one."""
        n = self.n_
        a2 = np.einsum("ij,ij->i", self.alpha_[:n], self.alpha_[:n])
        denom = np.diagonal(self.Q_)[:n] + np.diagonal(self.C_)[:n]
        return a2 / np.maximum(denom, _TINY)

    def _deletion_index(self) -> int:
        return int(np.argmin(self.deletion_scores()))

    def _delete(self, j: int) -> None:
        """Remove BV ``j`` and fold its information into the rest (SPEC §5 deletion)."""
        n = self.n_
        last = n - 1
        C, Q = self.C_, self.Q_
        a_star = self.alpha_[j].copy()
        c_star = C[j, j]
        q_star = max(Q[j, j], _TINY)
        Qs = Q[:, j].copy()
        Qs[j] = 0.0
        QC = Qs + C[:, j]
        QC[j] = 0.0
        qc = max(q_star + c_star, _TINY)
        # Qs and QC are zero at j and beyond n, so none of these touch row/column j or the
        # padding; row/column j is then overwritten by the last BV.
        self.alpha_ = dger(-1.0 / qc, QC, a_star, a=self.alpha_, overwrite_a=1)
        C = dger(1.0 / q_star, Qs, Qs, a=C, overwrite_a=1)
        C = dger(-1.0 / qc, QC, QC, a=C, overwrite_a=1)
        Q = dger(-1.0 / q_star, Qs, Qs, a=Q, overwrite_a=1)
        for M in (C, Q):
            if j != last:
                M[:, j] = M[:, last]
                M[j, :] = M[last, :]
            M[:, last] = 0.0
            M[last, :] = 0.0
        self.C_, self.Q_ = C, Q
        if j != last:
            self.alpha_[j] = self.alpha_[last]
            self.BV_[j] = self.BV_[last]
        self.alpha_[last] = 0.0
        self.BV_[last] = 0.0
        self.n_ = last
        self.deletions_ += 1

    def _symmetrise(self) -> None:
        n = self.n_
        for M in (self.C_, self.Q_):
            block = M[:n, :n]
            block[...] = 0.5 * (block + block.T)

    # -- Learner interface ---------------------------------------------------------------
    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        mean, var = self.predict_mean_var(x)
        conf = confidence_from_variance(var, self.noise_, self.k_star_ + self.noise_)
        return mean, float(conf)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        n = self.n_
        meta = {
            "size": n,
            "cap": int(self.C_.shape[0]),
            "ticks": self.ticks_,
            "deletions": self.deletions_,
        }
        arrays = {
            "BV": np.ascontiguousarray(self.BV_[:n]),
            "alpha": np.ascontiguousarray(self.alpha_[:n]),
            "C": np.ascontiguousarray(self.C_[:n, :n]),
            "Q": np.ascontiguousarray(self.Q_[:n, :n]),
        }
        return meta, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        try:
            n = int(meta["size"])
            cap = int(meta["cap"])
            ticks = int(meta["ticks"])
            deletions = int(meta["deletions"])
            BV, alpha, C, Q = (np.asarray(arrays[k]) for k in ("BV", "alpha", "C", "Q"))
        except (KeyError, TypeError, ValueError) as exc:
            raise LearnerFormatError(f"SOGP state incomplete: {exc}") from exc
        if not (0 <= n <= self.capacity_ and max(n, 1) <= cap <= self.capacity_ + 1):
            raise LearnerFormatError(f"SOGP state has an impossible size {n} / {cap}")
        shapes = {
            "BV": (BV, (n, self.in_dim)),
            "alpha": (alpha, (n, self.out_dim)),
            "C": (C, (n, n)),
            "Q": (Q, (n, n)),
        }
        for name, (arr, shape) in shapes.items():
            if arr.shape != shape or arr.dtype.kind != "f" or not np.all(np.isfinite(arr)):
                raise LearnerFormatError(f"SOGP state array {name!r} is malformed")
        if ticks < 0 or deletions < 0:
            raise LearnerFormatError("SOGP state counters are negative")
        self.n_ = 0
        self._allocate(cap)
        self.C_[:n, :n] = C
        self.Q_[:n, :n] = Q
        self.alpha_[:n] = alpha
        self.BV_[:n] = BV
        self.n_ = n
        self.ticks_ = ticks
        self.deletions_ = deletions

    def introspect(self) -> dict[str, Any]:
        return {
            "points_seen": self.n_seen_,
            "memory_bytes": int(
                self.C_.nbytes + self.Q_.nbytes + self.alpha_.nbytes + self.BV_.nbytes
            ),
            "basis_vectors": self.n_,
            "capacity": self.capacity_,
            "deletions": self.deletions_,
        }
