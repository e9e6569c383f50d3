"""Type-II maximum likelihood (ML-II) of the RBF kernel's hyper-parameters from a batch.

Fits the model the GP-family learners assume, with a signal variance added:

    y = f(x) + ε,   f ~ GP(0, s² k(x, x')),   ε ~ N(0, σn²),
    k(x, x') = exp(-Σ_j (x_j - x'_j)² / (2 w_j² d))   (the kernel of :mod:`kernels`),

by maximising the exact log marginal likelihood ``log p(Y | X, w, s², σn²)`` (summed over
output columns, which share the kernel as the outputs of SOGP do) with L-BFGS-B on the log
parameters and analytic gradients. The prior mean is zero, as in SOGP, so fit on the same
(unit-scaled) targets the learner will see.

**Relation to a learner's settings.** SOGP, ROGER's experts and :class:`ExactGP` use a
unit-amplitude kernel (``k* = 1``) and a noise variance σ0². The posterior mean depends only on
the ratio of noise to signal: ``s² k (s² K + σn² I)⁻¹ Y = k (K + (σn²/s²) I)⁻¹ Y``. So the
learner setting is ``noise = σ0² = σn² / s²`` (:attr:`KernelFit.noise`) with the fitted
widths ``w``; the learner's predictive variances are then the model's divided by ``s²``
(:attr:`KernelFit.signal_variance`), which leaves its confidence (a ratio of variances)
unchanged.

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> X = rng.uniform(-1, 1, (200, 2))
>>> Y = np.sin(3 * X[:, :1]) + 0.1 * rng.standard_normal((200, 1))  # x2 is irrelevant
>>> fit = fit_kernel(X, Y, ard=True)
>>> fit.w[1] > 5 * fit.w[0]
True
>>> sorted(fit.config_kwargs())  # e.g. SOGP.Config(**fit.config_kwargs())
['noise', 'w']
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from backend.learners.kernels import RBF

_LOG_2PI = math.log(2.0 * math.pi)
# Bounds of the search, relative to the data: widths in the kernel's /d convention on
# unit-scaled inputs, variances relative to the targets' mean square.
_LOG_W_BOUNDS = (math.log(1e-3), math.log(1e3))
_LOG_SIGNAL_BOUNDS = (math.log(1e-4), math.log(1e4))
_LOG_NOISE_BOUNDS = (math.log(1e-8), math.log(1e2))
_ISO_STARTS = (0.1, 0.3, 1.0)


@dataclass(frozen=True)
class KernelFit:
    """Fitted kernel hyper-parameters (see the module docstring for the parametrisation).

    Attributes
    ----------
    w : float or tuple of float
        Length scale(s) in the kernel's convention ``exp(-Σ (x_j - x'_j)² / (2 w_j² d))``: a
        float if isotropic, one per input dimension if ARD. Use as a learner's ``w``.
    noise : float
        ``σ0² = σn² / s²``: the noise variance relative to a unit-amplitude kernel, the
        learner's ``noise`` setting.
    signal_variance : float
        ``s²``, the prior variance of the latent function in target units².
    noise_variance : float
        ``σn²``, the observation noise variance in target units².
    log_marginal_likelihood : float
        ``log p(Y | X)`` at the fit, on the (sub-sampled) points used.
    initial_log_marginal_likelihood : float
        The same at the first starting point (isotropic ``w = 0.1``, ``s²`` the targets'
        mean square, ``σn² = 0.1 s²``), for comparison.
    n_points : int
        Number of points the likelihood was computed on (after sub-sampling).
    converged : bool
        Whether the optimiser reported success on the final (ARD or isotropic) fit.
    """

    w: float | tuple[float, ...]
    noise: float
    signal_variance: float
    noise_variance: float
    log_marginal_likelihood: float
    initial_log_marginal_likelihood: float
    n_points: int
    converged: bool
    history: dict[str, float] = field(default_factory=dict, compare=False)

    def config_kwargs(self) -> dict[str, Any]:
        """``{"w": ..., "noise": ...}`` for ``SOGP.Config``, ``ROGER.Config`` or ``ExactGP``."""
        return {"w": self.w, "noise": self.noise}


class _Objective:
    """Negative log marginal likelihood and its gradient in ``θ = (log w, log s², log σn²)``
    (``log w`` one entry if isotropic, ``d`` if ARD)."""

    def __init__(self, X: np.ndarray, Y: np.ndarray, ard: bool) -> None:
        self.X = X - X.mean(axis=0)  # translation-invariant kernel; centring helps rounding
        self.Y = Y
        self.ard = ard
        self.n, self.d = X.shape
        self.m = Y.shape[1]
        self.X2 = self.X**2

    def widths(self, theta: np.ndarray) -> np.ndarray:
        nw = self.d if self.ard else 1
        return np.broadcast_to(np.exp(theta[:nw]), (self.d,))

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        n, d, m = self.n, self.d, self.m
        w = self.widths(theta)
        s2, sn2 = math.exp(theta[-2]), math.exp(theta[-1])
        Kf = RBF(w, d).gram(self.X)
        Kf *= s2
        K = Kf.copy()
        K[np.diag_indices(n)] += sn2
        try:
            c = cho_factor(K, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return math.inf, np.zeros_like(theta)
        alpha = cho_solve(c, self.Y, check_finite=False)
        logdet = 2.0 * float(np.log(np.diagonal(c[0])).sum())
        nll = 0.5 * float(np.einsum("ij,ij->", self.Y, alpha)) + 0.5 * m * logdet
        nll += 0.5 * n * m * _LOG_2PI
        # dNLL/dθ_i = ½ tr(W ∂K/∂θ_i) with W = m K⁻¹ − α αᵀ.
        W = cho_solve(c, np.eye(n), check_finite=False)
        W *= m
        W -= alpha @ alpha.T
        M = W * Kf
        # Σ_ik M_ik (x_ij − x_kj)² for every j without forming the n × n × d differences.
        r = M.sum(axis=1)
        sq = 2.0 * (self.X2.T @ r) - 2.0 * np.einsum("ij,ij->j", self.X, M @ self.X)
        g_w = 0.5 * sq / (w**2 * d)  # ∂K/∂log w_j = Kf ⊙ (x_j − x'_j)² / (w_j² d)
        grad = np.empty_like(theta)
        grad[:-2] = g_w if self.ard else g_w.sum()
        grad[-2] = 0.5 * float(np.einsum("ij,ij->", W, Kf))
        grad[-1] = 0.5 * sn2 * float(np.trace(W))
        return nll, grad


def _minimise(obj: _Objective, theta0: np.ndarray, y2: float) -> tuple[np.ndarray, float, bool]:
    nw = len(theta0) - 2
    ly = math.log(y2)
    bounds = [_LOG_W_BOUNDS] * nw + [
        (_LOG_SIGNAL_BOUNDS[0] + ly, _LOG_SIGNAL_BOUNDS[1] + ly),
        (_LOG_NOISE_BOUNDS[0] + ly, _LOG_NOISE_BOUNDS[1] + ly),
    ]
    res = minimize(obj, theta0, jac=True, method="L-BFGS-B", bounds=bounds)
    return np.asarray(res.x), float(res.fun), bool(res.success)


def fit_kernel(
    X: np.ndarray,
    Y: np.ndarray,
    ard: bool = True,
    max_points: int = 1000,
    seed: int = 0,
) -> KernelFit:
    """ML-II widths and noise of the RBF kernel for the batch ``(X, Y)``.

    The isotropic fit is run from a few starting widths (0.1, 0.3, 1) and the best kept; with
    ``ard`` the ARD fit then starts from it, so it can only improve on it.

    Parameters
    ----------
    X : array (n, d)
        Inputs, in the units the learner will see (unit-scaled).
    Y : array (n, m) or (n,)
        Targets, likewise; the output columns share the kernel (their likelihoods add).
    ard : bool
        Fit one width per input dimension (for ``d > 1``; a 1-D fit is always isotropic).
    max_points : int
        At most this many points (a seeded random subset) enter the likelihood, whose cost is
        O(n³) per evaluation: 1000 points take about a second per optimiser step on one core.
    seed : int
        Seed of the sub-sample.

    Returns
    -------
    KernelFit
        Widths and relative noise to build a learner config from (``config_kwargs()``).

    Raises
    ------
    ValueError
        Mismatched or empty arrays, non-finite values, fewer than 3 points, or all-zero
        targets.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if Y.ndim == 1:
        Y = Y[:, None]
    if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y):
        raise ValueError(f"X and Y need matching rows: got shapes {X.shape} and {Y.shape}")
    if len(X) < 3 or X.shape[1] < 1 or Y.shape[1] < 1:
        raise ValueError(f"need at least 3 points with inputs and outputs, got {X.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("X and Y must be finite")
    if max_points < 3:
        raise ValueError("max_points must be at least 3")
    if len(X) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(X), max_points, replace=False))
        X, Y = X[keep], Y[keep]
    y2 = float(np.mean(Y**2))
    if not y2 > 0:
        raise ValueError("targets are all zero: nothing to fit")
    d = X.shape[1]
    ard = ard and d > 1

    iso = _Objective(X, Y, ard=False)
    history: dict[str, float] = {}
    best: tuple[np.ndarray, float, bool] | None = None
    initial = math.nan
    for w0 in _ISO_STARTS:
        theta0 = np.log([w0, y2, 0.1 * y2])
        if math.isnan(initial):
            initial = -iso(theta0)[0]
        cand = _minimise(iso, theta0, y2)
        history[f"iso_from_w{w0:g}"] = -cand[1]
        if best is None or cand[1] < best[1]:
            best = cand
    assert best is not None
    theta, nll, ok = best
    if ard:
        obj = _Objective(X, Y, ard=True)
        theta_ard0 = np.concatenate([np.full(d, theta[0]), theta[1:]])
        cand = _minimise(obj, theta_ard0, y2)
        history["ard"] = -cand[1]
        if cand[1] <= nll:
            theta, nll, ok = cand
        else:  # the optimiser stalled above its start; keep the isotropic optimum
            theta = theta_ard0
        widths = np.exp(theta[:d])
        w: float | tuple[float, ...] = tuple(float(a) for a in widths)
    else:
        w = float(math.exp(theta[0]))
    s2, sn2 = math.exp(theta[-2]), math.exp(theta[-1])
    return KernelFit(
        w=w,
        noise=sn2 / s2,
        signal_variance=s2,
        noise_variance=sn2,
        log_marginal_likelihood=-nll,
        initial_log_marginal_likelihood=initial,
        n_points=len(X),
        converged=ok,
        history=history,
    )
