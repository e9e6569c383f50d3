"""Sparse Online Gaussian Process regression (thesis Algorithm 4.1; Csató & Opper 2002).

The posterior over functions is kept on a basis-vector set BV of at most ``capacity`` (β)
inputs: ``α`` (|BV| × out_dim), ``C`` (|BV| × |BV|, negative definite) and ``Q`` (the inverse
Gram matrix of BV). Each update is O(β²): the formulas of SPEC §5, applied as rank-one updates
in place. Outputs are independent GPs with the same kernel; ``C`` and ``Q`` do not depend on
the targets, so every output dimension shares them and only ``α`` has a column per output.

Storage: ``C`` and ``Q`` are symmetric, so one Fortran-ordered ``(cap, cap)`` buffer ``M_``
holds both: C's lower triangle with its diagonal, Q's strict upper triangle, and Q's diagonal
in ``qd_``; ``α`` is a ``(cap, out_dim)`` buffer, ``cap ≤ β + 1``, and everything outside the
used ``|BV|`` block is kept exactly zero. Reads are BLAS ``dsymv`` on one triangle, updates
``dsyr`` on one triangle, in place on the whole buffer with zero-padded vectors: half the
memory of two full matrices and of their traffic, never a β × β temporary, and symmetric by
construction. The update reuses the kernel vector and ``C k`` of a prediction at the same
input (the loop's tick predicts, then updates); an append that deletes a BV applies both at
once, in three rank-one passes over C's triangle and two over Q's. ``cap`` grows
geometrically up to β + 1 (a new buffer a handful of times in a learner's life) so that small
SOGPs, e.g. young ROGER experts, stay small and cheap to copy.
"""

from __future__ import annotations

import math
from typing import Any, Self

import numpy as np
from pydantic import Field
from scipy.linalg.blas import dger, dsymv, dsyr

from backend.learners.base import Learner, LearnerConfig, LearnerFormatError
from backend.learners.bounds import CONFIG, BoundedWidth
from backend.learners.kernels import RBF
from backend.learners.registry import register

_LOG_2PI = math.log(2.0 * math.pi)
_TINY = 1e-300
_MIN_CAP = 8
# Safety factor times machine epsilon in the γ rounding bound (see SOGP._gamma_rounding).
_GAMMA_ROUNDING = 16 * np.finfo(float).eps


class SOGPConfig(LearnerConfig):
    """SOGP hyper-parameters (thesis settings by default).

    Attributes
    ----------
    w : float or tuple of float
        RBF length scale; the kernel is ``exp(-|x - x'|² / (2 w² d))``
        (see :mod:`backend.learners.kernels`). A sequence of ``in_dim`` length scales gives
        the ARD kernel ``exp(-Σ_j (x_j - x'_j)² / (2 w_j² d))`` (its length is checked when
        the learner is built); :func:`research.learners.hyperparams.fit_kernel` fits either.
    noise : float
        Observation noise variance σ0².
    capacity : int
        Maximum number of basis vectors β.
    tolerance : float
        Relative novelty threshold: a point whose residual ``γ = k* - kᵀQk`` is below
        ``tolerance · k*`` updates the posterior without becoming a basis vector.
    """

    model_config = CONFIG  # strict, finite, each field in a safe range (learners/bounds.py)

    w: BoundedWidth = 0.1
    noise: float = Field(0.1, ge=1e-6, le=1e4)
    capacity: int = Field(300, ge=1, le=100_000)
    tolerance: float = Field(1e-6, gt=0, lt=1)


@register
class SOGP(Learner):
    """Sparse online GP regressor.

    Examples
    --------
    >>> import numpy as np
    >>> gp = SOGP(1, 1, SOGP.Config(w=0.3, capacity=20))
    >>> X = np.linspace(-1, 1, 50).reshape(-1, 1)
    >>> gp.update_many(X, np.sin(3 * X))
    >>> y, conf = gp.predict([0.5])
    >>> bool(abs(y[0] - np.sin(1.5)) < 0.05), gp.size <= 20
    (True, True)
    """

    kind = "sogp"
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
        self.ticks_ = 0  # update rounds since creation (kept in the saved state)
        self.deletions_ = 0
        self._allocate(min(self.capacity_ + 1, _MIN_CAP))
        self.n_seen_ = 0

    def _allocate(self, cap: int) -> None:
        """Fresh zero buffers of capacity ``cap`` holding the current used block."""
        n = self.n_
        M = np.zeros((cap, cap), order="F")
        qd = np.zeros(cap)
        alpha = np.zeros((cap, self.out_dim), order="F")
        BV = np.zeros((cap, self.in_dim))
        if n:
            M[:n, :n] = self.M_[:n, :n]
            qd[:n] = self.qd_[:n]
            alpha[:n] = self.alpha_[:n]
            BV[:n] = self.BV_[:n]
        self._adopt(M, qd, alpha, BV)

    def _adopt(self, M: np.ndarray, qd: np.ndarray, alpha: np.ndarray, BV: np.ndarray) -> None:
        self.M_, self.qd_, self.alpha_, self.BV_ = M, qd, alpha, BV
        # A writable view of M's diagonal (C's diagonal), and room to keep it aside while a
        # rank-k update of Q's triangle writes over it.
        self._diag = M.reshape(-1, order="F")[:: M.shape[0] + 1]
        self._diag_keep = np.empty(M.shape[0])
        self._last: tuple[bytes, np.ndarray, np.ndarray, np.ndarray, float] | None = None

    def __getstate__(self) -> dict[str, Any]:
        # _diag is a view into M_; pickle and deepcopy would copy it as a separate array.
        state = self.__dict__.copy()
        for name in ("_diag", "_diag_keep", "_last"):
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._adopt(self.M_, self.qd_, self.alpha_, self.BV_)

    def _reserve(self, m: int) -> None:
        cap = self.M_.shape[0]
        if m > cap:
            self._allocate(min(self.capacity_ + 1, max(m, cap + cap // 2, _MIN_CAP)))

    @property
    def size(self) -> int:
        """Number of basis vectors |BV|."""
        return self.n_

    @property
    def C_(self) -> np.ndarray:  # noqa: N802 (the thesis' name, as the other state)
        """``C`` as a full symmetric ``(cap, cap)`` array (a new one: the learner keeps only
        its lower triangle; for inspection and tests, not for the tick)."""
        low = np.tril(self.M_)
        return np.asfortranarray(low + np.tril(low, -1).T)

    @property
    def Q_(self) -> np.ndarray:  # noqa: N802
        """``Q`` as a full symmetric ``(cap, cap)`` array (a new one, see :attr:`C_`)."""
        up = np.triu(self.M_, 1)
        Q = np.asfortranarray(up + up.T)
        np.fill_diagonal(Q, self.qd_)
        return Q

    @property
    def nbytes(self) -> int:
        """Bytes of the learner's buffers."""
        return int(self.M_.nbytes + self.qd_.nbytes + self.alpha_.nbytes + self.BV_.nbytes)

    # -- the fast interface ROGER uses ---------------------------------------------------
    def predict_mean_var(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Predictive mean ``kᵀα`` (shape ``(out_dim,)``) and variance ``σ0² + k* + kᵀCk`` of
        the target at an already validated input ``x`` (1-D float array of ``in_dim``).

        An empty SOGP returns the GP prior: mean 0, variance ``k* + σ0²``. The products are
        kept until the next update, which reuses them when it is for the same ``x`` (the
        loop's tick predicts and then updates at one input)."""
        if self.n_ == 0:
            return np.zeros(self.out_dim), self.k_star_ + self.noise_
        hit = self._products(x)
        return hit[2].copy(), self.noise_ + hit[3]

    def _products(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``k``, ``Ck`` (both zero-padded to ``cap``), ``kᵀα`` and ``max(k* + kᵀCk, 0)`` at
        ``x`` (``n > 0``), from the last prediction when it was at this input and nothing has
        changed since."""
        key = x.tobytes()
        hit = self._last
        if hit is not None and hit[0] == key:
            return hit[1], hit[2], hit[3], hit[4]
        n = self.n_
        k = np.zeros(self.M_.shape[0])
        k[:n] = self.kernel_.vector(self.BV_[:n], x)
        Ck = dsymv(1.0, self.M_, k, lower=1)
        mean = k[:n] @ self.alpha_[:n]
        s2 = self.k_star_ + float(k @ Ck)
        s2 = s2 if s2 > 0.0 else 0.0
        self._last = (key, k, Ck, mean, s2)
        return k, Ck, mean, s2

    def _q_times(self, k: np.ndarray) -> np.ndarray:
        """``Q k`` from Q's triangle: ``dsymv`` on the upper half reads C's diagonal, which
        is swapped for Q's."""
        Qk = dsymv(1.0, self.M_, k, lower=0)
        Qk += (self.qd_ - self._diag) * k
        return Qk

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
        cap = min(self.M_.shape[0], max(_MIN_CAP, n + 1 + n // 4))
        M = np.zeros((cap, cap), order="F")
        qd = np.zeros(cap)
        alpha = np.zeros((cap, self.out_dim), order="F")
        BV = np.zeros((cap, self.in_dim))
        if n:
            M[:n, :n] = self.M_[:n, :n]
            qd[:n] = self.qd_[:n]
            alpha[:n] = self.alpha_[:n]
            BV[:n] = self.BV_[:n]
        new._adopt(M, qd, alpha, BV)
        return new

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        """Absorb one validated pair (SPEC §5): project onto BV if ``x`` is not novel, else
        append it, then delete the least informative BV while |BV| > β."""
        n = self.n_
        kstar = self.k_star_
        if n:
            k, Ck, m, s2 = self._products(x)
            e_hat = self._q_times(k)
            gamma = kstar - float(k @ e_hat)
        else:
            k = Ck = e_hat = np.zeros(self.M_.shape[0])
            m = np.zeros(self.out_dim)
            s2 = kstar
            gamma = kstar
        self._last = None  # the state changes below
        r = -1.0 / (self.noise_ + s2)
        q = -r * (y - m)

        tol = self.config.tolerance * kstar
        if gamma < max(tol, self._gamma_rounding(k)):
            # Not novel: fold the point into the existing BV (the posterior moves within
            # their span). γ ≥ 0 up to rounding, so η ≈ 1 and is guarded away from 0.
            gamma = max(gamma, 0.0)
            eta = 1.0 / (1.0 + gamma * r)
            s_hat = Ck + e_hat  # zero in the padding, as both are
            self.alpha_ = dger(eta, s_hat, q, a=self.alpha_, overwrite_a=1)
            self.M_ = dsyr(r * eta, s_hat, lower=1, a=self.M_, overwrite_a=1)
        else:
            redundant = self._made_redundant(e_hat[:n], gamma, tol)
            self._reserve(n + 1)
            # The update vectors [e, Qs, s, QC] as the (contiguous) columns of one block.
            W = np.zeros((self.M_.shape[0], 4), order="F")
            e, s = W[:, 0], W[:, 2]
            s[:n] = Ck[:n]
            s[n] = 1.0
            e[:n] = e_hat[:n]
            e[n] = -1.0
            self.BV_[n] = x
            if redundant >= 0 or n + 1 > self.capacity_:
                self._append_and_delete(W, q, r, gamma, redundant)
            else:
                # Row/column n are zero (padding), so [α; 0], [C 0; 0 0] and [Q 0; 0 0] are
                # the buffers as they stand.
                self.alpha_ = dger(1.0, s, q, a=self.alpha_, overwrite_a=1)
                self.M_ = dsyr(r, s, lower=1, a=self.M_, overwrite_a=1)
                self._q_rank_ones((1.0 / gamma, e))
                self.qd_ += e * e / gamma
                self.n_ = n + 1
            while self.n_ > self.capacity_:  # only after a load with a smaller capacity
                self._delete(self._deletion_index())
        self.ticks_ += 1

    def _q_rank_ones(self, *terms: tuple[float, np.ndarray]) -> None:
        """``Q += Σ c vvᵀ`` for the ``(c, v)`` terms on Q's (upper) triangle of ``M`` by BLAS
        ``dsyr``, leaving C's diagonal, which that triangle shares, as it was (the caller
        updates ``qd_``)."""
        np.copyto(self._diag_keep, self._diag)
        for c, v in terms:
            self.M_ = dsyr(c, v, lower=0, a=self.M_, overwrite_a=1)
        np.copyto(self._diag, self._diag_keep)

    def _append_and_delete(
        self, W: np.ndarray, q: np.ndarray, r: float, gamma: float, redundant: int
    ) -> None:
        """Append the point (``α += s qᵀ``, ``C += r ssᵀ``, ``Q += eeᵀ/γ``; ``e`` and ``s`` are
        columns 0 and 2 of ``W``) and delete one BV (the redundant one, else the lowest-scoring
        one after the append), with one pass over each triangle.

        The deletion formulas read only column ``j`` and the diagonals of the appended
        matrices, which are formed here from the rank-one terms without applying them; the
        append and the deletion terms then go in together: three in-place ``dsyr`` passes over
        C's triangle and two over Q's (measured faster here than one ``dsyr2k`` of rank 3 and
        one of rank 2; the old tick made six ``dger`` passes over two full matrices). Same
        formulas as :meth:`_delete` applied after the append."""
        n1 = self.n_ + 1  # size after the append; the new BV is at index n1 - 1
        M, alpha, qd = self.M_, self.alpha_, self.qd_
        e, Qs, s, QC = W[:, 0], W[:, 1], W[:, 2], W[:, 3]
        inv_g = 1.0 / gamma
        if redundant >= 0:
            j = redundant
        else:
            # Deletion scores of the appended state (see deletion_scores).
            sn = s[:n1]
            en = e[:n1]
            a_new = dger(1.0, s, q, a=alpha)  # α + s qᵀ in a new Fortran buffer
            a2 = np.einsum("ij,ij->i", a_new, a_new)[:n1]
            denom = qd[:n1] + en * en * inv_g
            denom += self._diag[:n1]
            denom += r * sn * sn
            j = int(np.argmin(a2 / np.maximum(denom, _TINY)))
        sj = float(s[j])
        ej = float(e[j])
        a_star = alpha[j] + sj * q
        # Column j of the appended Q and C, from their triangles.
        Qs[:j] = M[:j, j]
        Qs[j] = qd[j]
        Qs[j + 1 :] = M[j, j + 1 :]
        Qs += (ej * inv_g) * e
        Cj = np.empty_like(Qs)
        Cj[:j] = M[j, :j]
        Cj[j:] = M[j:, j]
        Cj += (r * sj) * s
        q_star = max(float(Qs[j]), _TINY)
        c_star = float(Cj[j])
        Qs[j] = 0.0
        np.add(Qs, Cj, out=QC)
        QC[j] = 0.0
        qc = max(q_star + c_star, _TINY)
        # C += Qs Qsᵀ/q* + r ssᵀ − QC QCᵀ/qc ;  Q += eeᵀ/γ − Qs Qsᵀ/q* ;
        # α += s qᵀ − QC a*ᵀ/qc. Qs and QC are zero at j and in the padding beyond n1.
        M = dsyr(1.0 / q_star, Qs, lower=1, a=M, overwrite_a=1)
        M = dsyr(r, s, lower=1, a=M, overwrite_a=1)
        self.M_ = dsyr(-1.0 / qc, QC, lower=1, a=M, overwrite_a=1)
        self._q_rank_ones((inv_g, e), (-1.0 / q_star, Qs))
        qd += e * e * inv_g
        qd -= Qs * Qs / q_star
        self.alpha_ = alpha = dger(1.0, s, q, a=alpha, overwrite_a=1)
        self.alpha_ = alpha = dger(-1.0 / qc, QC, a_star, a=alpha, overwrite_a=1)
        self.n_ = n1
        self._move_last_to(j)

    def _move_last_to(self, j: int) -> None:
        """Drop BV ``j`` after its information has been folded in: the last BV takes its
        row/column, and the last row/column become padding (zero).

        ``M`` holds C's lower triangle (``C[i, j]`` at ``M[max, min]``) and Q's strict upper
        one (at ``M[min, max]``), so row/column ``last`` of each moves into the places of
        index ``j`` in its own triangle."""
        M, qd = self.M_, self.qd_
        last = self.n_ - 1
        if j != last:
            M[j, :j] = M[last, :j]  # C[j, i<j]
            M[j + 1 : last, j] = M[last, j + 1 : last]  # C[i>j, j]
            M[j, j] = M[last, last]
            M[:j, j] = M[:j, last]  # Q[i<j, j]
            M[j, j + 1 : last] = M[j + 1 : last, last]  # Q[j, i>j]
            qd[j] = qd[last]
            self.alpha_[j] = self.alpha_[last]
            self.BV_[j] = self.BV_[last]
        M[:, last] = 0.0
        M[last, :] = 0.0
        qd[last] = 0.0
        self.alpha_[last] = 0.0
        self.BV_[last] = 0.0
        self.n_ = last
        self.deletions_ += 1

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
        q_max = float(self.qd_[:n].max())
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
        q_new = self.qd_[:n] + e_hat * e_hat / gamma
        j = int(np.argmax(q_new))
        return j if q_new[j] * tol > 1.0 else -1

    # -- sparsification ------------------------------------------------------------------
    def deletion_scores(self) -> np.ndarray:
        """Score ε_i = ‖α_i‖² / (Q_ii + C_ii) of each BV: the loss from removing it (the
        lowest is deleted first). This is the form in the thesis author's code; the thesis
        text prints a shorter one."""
        n = self.n_
        a2 = np.einsum("ij,ij->i", self.alpha_[:n], self.alpha_[:n])
        denom = self.qd_[:n] + self._diag[:n]
        return a2 / np.maximum(denom, _TINY)

    def _deletion_index(self) -> int:
        return int(np.argmin(self.deletion_scores()))

    def _delete(self, j: int) -> None:
        """Remove BV ``j`` and fold its information into the rest (SPEC §5 deletion)."""
        self._last = None
        M, qd = self.M_, self.qd_
        a_star = self.alpha_[j].copy()
        c_star = float(M[j, j])
        q_star = max(float(qd[j]), _TINY)
        Qs = np.empty(M.shape[0])
        Qs[:j] = M[:j, j]
        Qs[j] = 0.0
        Qs[j + 1 :] = M[j, j + 1 :]
        QC = Qs.copy()
        QC[:j] += M[j, :j]
        QC[j + 1 :] += M[j + 1 :, j]
        qc = max(q_star + c_star, _TINY)
        # Qs and QC are zero at j and beyond n, so none of these touch row/column j or the
        # padding; row/column j is then overwritten by the last BV.
        self.alpha_ = dger(-1.0 / qc, QC, a_star, a=self.alpha_, overwrite_a=1)
        self.M_ = dsyr(1.0 / q_star, Qs, lower=1, a=self.M_, overwrite_a=1)
        self.M_ = dsyr(-1.0 / qc, QC, lower=1, a=self.M_, overwrite_a=1)
        self._q_rank_ones((-1.0 / q_star, Qs))
        self.qd_ -= Qs * Qs / q_star
        self._move_last_to(j)

    # -- Learner interface ---------------------------------------------------------------
    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        mean, var = self.predict_mean_var(x)
        # confidence_from_variance in scalar arithmetic (the same operations, no arrays).
        prior = self.k_star_ + self.noise_
        conf = (prior - var) / (prior - self.noise_)
        return mean, min(max(conf, 0.0), 1.0)

    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        n = self.n_
        meta = {
            "size": n,
            "cap": int(self.M_.shape[0]),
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
        # Symmetric matrices: C's lower triangle and Q's strict upper one share M.
        self.M_[:n, :n] = np.tril(C) + np.triu(Q, 1)
        self.qd_[:n] = np.diagonal(Q)
        self.alpha_[:n] = alpha
        self.BV_[:n] = BV
        self.n_ = n
        self.ticks_ = ticks
        self.deletions_ = deletions

    def introspect(self) -> dict[str, Any]:
        return {
            "points_seen": self.n_seen_,
            "memory_bytes": self.nbytes,
            "basis_vectors": self.n_,
            "capacity": self.capacity_,
            "deletions": self.deletions_,
        }
