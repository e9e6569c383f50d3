"""Exact (batch) Gaussian process regression with the RBF kernel of SOGP.

The accuracy ceiling for the function-learning benchmarks, the reference SOGP is tested
against (with β ≥ n, SOGP *is* this posterior, computed online) and, refitted after every
point, the naive O(n³)-per-update baseline of the speed benchmark. Not an online learner, so
it is not in the learner registry.

Posterior with ``K = k(X, X)``, noise σ0² and independent outputs:
mean ``k(x, X) (K + σ0² I)⁻¹ Y``, variance ``σ0² + k* − k(x, X) (K + σ0² I)⁻¹ k(X, x)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from backend.learners.kernels import RBF


class ExactGP:
    """Batch GP regression.

    Parameters
    ----------
    in_dim : int
        Input dimension (it scales the kernel exponent).
    w : float or sequence of float
        RBF length scale, or one per input dimension (ARD), as in
        :class:`backend.learners.sogp.SOGPConfig`.
    noise : float
        Observation noise variance σ0².

    Examples
    --------
    >>> import numpy as np
    >>> X = np.linspace(-1, 1, 30).reshape(-1, 1)
    >>> gp = ExactGP(1, w=0.3, noise=0.01).fit(X, np.sin(3 * X))
    >>> mean, var = gp.predict(np.array([[0.5]]))
    >>> bool(abs(mean[0, 0] - np.sin(1.5)) < 0.05)
    True

    ARD widths, one per input dimension (here the second input barely matters):

    >>> X2 = np.c_[X, X[::-1]]
    >>> gp2 = ExactGP(2, w=(0.3, 10.0), noise=0.01).fit(X2, np.sin(3 * X))
    >>> bool(abs(gp2.predict(X2[10:11])[0][0, 0] - np.sin(3 * X[10, 0])) < 0.05)
    True
    """

    def __init__(
        self, in_dim: int, w: float | Sequence[float] | np.ndarray = 0.1, noise: float = 0.1
    ) -> None:
        if not noise > 0:
            raise ValueError("noise must be positive")
        self.kernel = RBF(w, in_dim)
        self.noise = float(noise)
        self.X_: np.ndarray | None = None

    def fit(self, X: np.ndarray, Y: np.ndarray) -> ExactGP:
        """Condition on inputs ``X`` (n, in_dim) and targets ``Y`` (n, out_dim) or (n,)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        Y = np.asarray(Y, dtype=float)
        Y = Y.reshape(len(Y), -1)
        if X.shape[1] != self.kernel.in_dim or len(X) != len(Y) or len(X) == 0:
            raise ValueError(f"bad shapes X {X.shape}, Y {Y.shape}")
        K = self.kernel.gram(X)
        K[np.diag_indices_from(K)] += self.noise
        self.chol_ = cho_factor(K, lower=True)
        self.weights_ = cho_solve(self.chol_, Y)
        self.X_ = X
        return self

    def predict(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ``(m, out_dim)`` and predictive variance ``(m,)`` of the targets."""
        if self.X_ is None:
            raise RuntimeError("fit the GP first")
        X = np.atleast_2d(np.asarray(X, dtype=float))
        Ks = self.kernel.gram(X, self.X_)
        mean = Ks @ self.weights_
        L = self.chol_[0]
        v = solve_triangular(L, Ks.T, lower=True)
        var = self.noise + self.kernel.k_star - np.einsum("ij,ij->j", v, v)
        return mean, np.maximum(var, self.noise)
