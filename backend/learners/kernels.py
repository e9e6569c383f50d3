"""The RBF (squared-exponential) kernel shared by SOGP, ROGER's experts and the exact GP.

Form used here, after the thesis author's own SOGP code (MLDemos):

    k(x, x') = exp(-|x - x'|² / (2 w² d))

with ``w`` a length scale and ``d`` the input dimension. Eq. 4.11 of the thesis writes the same
kernel as ``exp(-0.5 |x - x'|² / σ_k²)`` with a width ``σ_k²``; the two agree for
``σ_k² = w² d``. Dividing by ``d`` keeps one setting of ``w`` meaningful across input
dimensions: for inputs in [-1, 1]^d the mean squared distance grows like ``d``, so the thesis'
``w = 0.1`` gives the same kernel values per coordinate of difference in 1-D and in the
AIBO's 24-D perception. ``k(x, x) = 1`` always (``K_STAR``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

K_STAR = 1.0
"""k(x, x) of the RBF kernel: the prior variance of the latent function."""


class RBF:
    """RBF kernel ``exp(-|x - x'|² / (2 w² d))``.

    Parameters
    ----------
    width : float
        Length scale ``w`` (> 0).
    in_dim : int
        Input dimension ``d`` dividing the exponent.

    Examples
    --------
    >>> k = RBF(0.1, 1)
    >>> float(k.vector(np.array([[0.0], [0.1]]), np.array([0.0]))[1])  # exp(-0.5)
    0.6065306597126334
    """

    __slots__ = ("gain", "in_dim", "width")

    def __init__(self, width: float, in_dim: int) -> None:
        if not width > 0:
            raise ValueError("kernel width must be positive")
        if in_dim < 1:
            raise ValueError("in_dim must be positive")
        self.width = float(width)
        self.in_dim = int(in_dim)
        # exp(-gain |x - x'|²): the one constant the hot path needs.
        self.gain = 1.0 / (2.0 * self.width**2 * self.in_dim)

    @property
    def k_star(self) -> float:
        """k(x, x) (the same for every x)."""
        return K_STAR

    def vector(self, B: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``k(b_i, x)`` for each row ``b_i`` of ``B`` (shape ``(n, d)``), as a new ``(n,)``
        array. Differences are formed directly (not by expanding |b|² - 2b·x + |x|²) so that
        near-duplicate inputs get kernel values accurate to rounding, which the SOGP novelty
        test ``γ = k* - kᵀQk`` depends on."""
        diff = B - x
        sq = np.einsum("ij,ij->i", diff, diff)
        sq *= -self.gain
        return np.exp(sq, out=sq)

    def gram(self, A: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
        """The ``(len(A), len(B))`` matrix ``k(a_i, b_j)`` (``B`` defaults to ``A``)."""
        A = np.atleast_2d(A)
        B = A if B is None else np.atleast_2d(B)
        sq = cdist(A, B, "sqeuclidean")
        sq *= -self.gain
        return np.exp(sq, out=sq)
