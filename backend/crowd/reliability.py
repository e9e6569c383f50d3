"""How reliable is each demonstrator of a crowd, from their demonstrations alone (§3.5.1).

Model (after Raykar et al., "Learning from crowds", the thesis' ref. [9], for regression):
every demonstrator ``j`` shows the same latent policy ``f`` plus their own noise,
``y = f(x) + ε_j``, ``ε_j ~ N(0, σ_j² I)``; a careless or confused demonstrator has a
large ``σ_j²``. ``f`` is a GP with the learners' RBF kernel (:mod:`backend.learners.kernels`,
``k(x, x') = exp(-|x - x'|² / (2 w² d))``) in the subset-of-regressors form on ``m``
centres drawn from the data, so that the noise of each sample can be its demonstrator's::

    α = (K_mm + Σ_k K_kmᵀ K_km / σ_k²)⁻¹ Σ_k K_kmᵀ Y_k / σ_k²,   f(x) = k(x, C) α.

The estimate alternates (a fixed point of the likelihood, as in Raykar's EM):

1. for each demonstrator ``j`` fit ``f_{-j}`` on everybody *else*, each sample weighted by
   the precision ``1/σ_k²`` of its demonstrator (so an unreliable demonstrator barely
   shapes the reference others are judged by);
2. ``σ_j²`` ← mean squared error of ``j``'s actions against ``f_{-j}`` (per sample and
   action dimension).

Leaving ``j`` out matters: a flexible model fitted with ``j``'s own samples follows their
noise and makes everyone look consistent. Everything goes through the per-demonstrator
``K_jmᵀ K_jm``, ``K_jmᵀ Y_j`` and ``|Y_j|²``, so one iteration costs ``O(k m³)`` whatever
the number of samples.

``σ_j²`` is the demonstrator's disagreement with the crowd's consensus policy: it includes
what the consensus cannot predict (states only ``j`` visited, the model's own error), which
is common to all and acts as a floor. **Reliability** is the precision relative to a typical
demonstrator, ``r_j = min(1, median_k σ_k² / σ_j²)`` in (0, 1]: 1 for the better half of
the crowd (which is assumed reliable, as crowdsourcing must), ``1/4`` for one whose
actions are twice as far off (in RMS) as the median's. It is the weight of ``j``'s samples
when training (:func:`resample_by_weight`); filtering drops demonstrators below a
threshold.

Actions and perceptions are expected scaled to [-1, 1] (what the learners see). Pure numpy:
no web, database or asyncio.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve, solve
from scipy.spatial.distance import cdist

NOISE_FLOOR = 1e-6
"""Smallest σ_j² (a demonstrator who agrees exactly must not get an infinite weight)."""


@dataclass(frozen=True)
class ReliabilityEstimate:
    """Per-demonstrator noise and reliability.

    Attributes
    ----------
    demonstrators : ndarray
        ``(k,)`` the ids, sorted.
    noise_var : ndarray
        ``(k,)`` estimated ``σ_j²`` (squared action error per dimension, [-1, 1] units).
    reliability : ndarray
        ``(k,)`` ``min(1, median σ² / σ_j²)`` in (0, 1].
    samples : ndarray
        ``(k,)`` samples of each demonstrator the estimate used.
    iterations : int
        Fixed-point iterations run.
    """

    demonstrators: np.ndarray
    noise_var: np.ndarray
    reliability: np.ndarray
    samples: np.ndarray
    iterations: int

    def of(self, who: np.ndarray, attribute: str = "reliability") -> np.ndarray:
        """``reliability`` (or ``noise_var``) of the demonstrator of each sample."""
        values = getattr(self, attribute)
        idx = np.searchsorted(self.demonstrators, who)
        idx = np.clip(idx, 0, len(self.demonstrators) - 1)
        if not np.array_equal(self.demonstrators[idx], np.asarray(who)):
            raise KeyError("a sample's demonstrator is not in the estimate")
        return values[idx]

    def reliable(self, threshold: float) -> np.ndarray:
        """Ids of the demonstrators whose reliability is at least ``threshold``."""
        return self.demonstrators[self.reliability >= threshold]

    def to_dict(self) -> dict[str, Any]:
        return {
            str(int(d)): {
                "noise_var": round(float(v), 6),
                "reliability": round(float(r), 4),
                "samples": int(n),
            }
            for d, v, r, n in zip(
                self.demonstrators, self.noise_var, self.reliability, self.samples, strict=True
            )
        }


def _rbf(A: np.ndarray, B: np.ndarray, w: float) -> np.ndarray:
    return np.exp(-cdist(A, B, "sqeuclidean") / (2.0 * w * w * A.shape[1]))


def _thin(idx: np.ndarray, n: int | None) -> np.ndarray:
    if n is None or len(idx) <= n:
        return idx
    return idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]


def _solve(A: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``A⁻¹ rhs`` for a symmetric positive definite ``A`` (Cholesky; LU if that fails)."""
    try:
        return cho_solve(cho_factor(A), rhs)
    except LinAlgError:
        return solve(A, rhs)


def estimate_reliability(
    X: np.ndarray,
    Y: np.ndarray,
    who: np.ndarray,
    *,
    width: float = 0.5,
    centers: int = 200,
    max_per_demonstrator: int | None = 4000,
    iterations: int = 20,
    tol: float = 1e-3,
    seed: int = 0,
) -> ReliabilityEstimate:
    """Estimate each demonstrator's noise ``σ_j²`` and reliability from their samples.

    Parameters
    ----------
    X, Y
        ``(n, d_in)`` perceptions and ``(n, d_out)`` actions, scaled to [-1, 1].
    who
        ``(n,)`` integer id of the demonstrator of each sample.
    width
        Kernel length scale ``w``: wider than the learners' 0.2, since the reference
        must extrapolate somewhat to the states only ``j`` visited.
    centers
        Number ``m`` of kernel centres (drawn from all samples).
    max_per_demonstrator
        Use at most this many samples of each demonstrator (evenly spaced; None: all).
    iterations, tol
        Stop after ``iterations`` or when no ``σ_j²`` changes by more than ``tol``
        (relative).
    seed
        Seed of the centre draw.

    Raises
    ------
    ValueError
        Fewer than two demonstrators, mismatched shapes, or non-finite values.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    who = np.asarray(who)
    if Y.ndim == 1:
        Y = Y[:, None]
    if X.ndim != 2 or len(X) != len(Y) or len(X) != len(who):
        raise ValueError(f"need X (n, d), Y (n, k), who (n,); got {X.shape} {Y.shape} {who.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("X and Y must be finite")
    if width <= 0 or centers < 1 or iterations < 1:
        raise ValueError("width must be > 0, centers and iterations >= 1")
    ids = np.unique(who)
    if len(ids) < 2:
        raise ValueError("need at least two demonstrators to judge one against the others")
    groups = [_thin(np.flatnonzero(who == d), max_per_demonstrator) for d in ids]
    used = np.concatenate(groups)
    rng = np.random.default_rng(seed)
    C = np.unique(X[rng.choice(used, size=min(centers, len(used)), replace=False)], axis=0)
    m, d_out = len(C), Y.shape[1]
    # jitter: near-duplicate centres (a low-dimensional perception) make K_mm singular
    Kmm = _rbf(C, C, width) + 1e-6 * np.eye(m)
    G = np.empty((len(ids), m, m))
    B = np.empty((len(ids), m, d_out))
    yy = np.empty(len(ids))
    n = np.array([len(g) for g in groups], dtype=float)
    for j, g in enumerate(groups):
        K = _rbf(X[g], C, width)
        G[j] = K.T @ K
        B[j] = K.T @ Y[g]
        yy[j] = float(np.sum(Y[g] ** 2))
    sigma2 = np.ones(len(ids))
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (the count is reported)
        prec = 1.0 / sigma2
        G_all = np.tensordot(prec, G, axes=1)
        B_all = np.tensordot(prec, B, axes=1)
        new = np.empty_like(sigma2)
        for j in range(len(ids)):
            alpha = _solve(Kmm + G_all - prec[j] * G[j], B_all - prec[j] * B[j])
            ss = yy[j] - 2.0 * np.sum(alpha * B[j]) + np.sum(alpha * (G[j] @ alpha))
            new[j] = max(ss / (n[j] * d_out), NOISE_FLOOR)
        change = np.max(np.abs(new - sigma2) / sigma2)
        sigma2 = new
        if change < tol:
            break
    return ReliabilityEstimate(
        demonstrators=ids,
        noise_var=sigma2,
        reliability=np.minimum(1.0, np.median(sigma2) / sigma2),
        samples=n.astype(int),
        iterations=it,
    )


def resample_by_weight(weights: np.ndarray, n: int) -> np.ndarray:
    """Sorted indices of at most about ``n`` samples, sample ``i`` kept with probability
    ``p_i = w_i · min(n / Σw, 1 / max w)``, spread evenly (systematic sampling on the
    cumulative ``p``; deterministic).

    This is how a learner without per-sample weights (SOGP's noise is one σ0²) is given
    weighted data: the kept share of each demonstrator's samples is proportional to their
    weight, also when there are fewer than ``n`` samples (the heaviest are then all kept).
    Order is kept: an online learner sees the stream in the order it was logged.
    """
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1 or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be a 1-D array of finite values >= 0")
    if n < 1:
        raise ValueError("n must be >= 1")
    total = w.sum()
    if total <= 0:
        return np.zeros(0, dtype=int)
    cum = np.cumsum(w * min(n / total, 1.0 / w.max()))
    # an index is kept when the running count crosses an integer within it (at most once,
    # as every p_i <= 1); the small offset keeps a run of p = 1 from losing its first
    before = np.concatenate([[0.0], cum[:-1]])
    return np.flatnonzero(np.floor(cum + 1e-9) > np.floor(before + 1e-9))
