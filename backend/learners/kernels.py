"""The RBF (squared-exponential) kernel shared by SOGP, ROGER's experts and the exact GP.

Form used here, after the thesis author's own SOGP code (MLDemos):

    k(x, x') = exp(-|x - x'|² / (2 w² d))

with ``w`` a length scale and ``d`` the input dimension. Eq. 4.11 of the thesis writes the same
kernel as ``exp(-0.5 |x - x'|² / σ_k²)`` with a width ``σ_k²``; the two agree for
``σ_k² = w² d``. Dividing by ``d`` keeps one setting of ``w`` meaningful across input
dimensions: for inputs in [-1, 1]^d the mean squared distance grows like ``d``, so the thesis'
``w = 0.1`` gives the same kernel values per coordinate of difference in 1-D and in the
AIBO's 24-D perception. ``k(x, x) = 1`` always (``K_STAR``).

ARD (automatic relevance determination): ``w`` may instead be one length scale per input
dimension, ``k(x, x') = exp(-Σ_j (x_j - x'_j)² / (2 w_j² d))``, keeping the ``/d`` so that a
constant vector ``(w, ..., w)`` is the isotropic kernel of width ``w``. Widths are usually
fitted by maximising the marginal likelihood (:mod:`research.learners.hyperparams`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, Field

K_STAR = 1.0
"""k(x, x) of the RBF kernel: the prior variance of the latent function."""


def _plain_width(v: Any) -> Any:
    """numpy scalars and arrays (e.g. from a fit) into the float / tuple pydantic checks."""
    if isinstance(v, np.ndarray):
        return v.item() if v.ndim == 0 else tuple(float(a) for a in v.ravel())
    if isinstance(v, np.floating | np.integer):
        return float(v)
    return v


PositiveFloat = Annotated[float, Field(gt=0)]
Width = Annotated[
    PositiveFloat | Annotated[tuple[PositiveFloat, ...], Field(min_length=1)],
    BeforeValidator(_plain_width),
]
"""Config type of a kernel width: one length scale (isotropic) or one per input dimension
(ARD, whose length is checked against ``in_dim`` when the kernel is built)."""


class RBF:
    """RBF kernel ``exp(-Σ_j (x_j - x'_j)² / (2 w_j² d))``, isotropic (one ``w``) or ARD.

    Parameters
    ----------
    width : float or sequence of float
        Length scale ``w`` (> 0), or ``in_dim`` length scales ``w_j`` (all > 0, finite).
    in_dim : int
        Input dimension ``d`` dividing the exponent.

    Attributes
    ----------
    width : float or tuple of float
        The width as given (a float for the isotropic kernel).
    ard : bool
        Whether the widths are per input dimension.

    Raises
    ------
    ValueError
        A non-positive width, or an ARD width vector whose length is not ``in_dim``.

    Examples
    --------
    >>> k = RBF(0.1, 1)
    >>> float(k.vector(np.array([[0.0], [0.1]]), np.array([0.0]))[1])  # exp(-0.5)
    0.6065306597126334
    >>> float(RBF([0.1, 1.0], 2).gram(np.zeros((1, 2)), np.array([[0.2, 0.0]]))[0, 0])
    0.36787944117144233
    """

    __slots__ = ("ard", "gain", "in_dim", "scale", "width")

    def __init__(self, width: float | Sequence[float] | np.ndarray, in_dim: int) -> None:
        if in_dim < 1:
            raise ValueError("in_dim must be positive")
        self.in_dim = int(in_dim)
        if np.ndim(width) == 0:
            w = float(width)  # type: ignore[arg-type]
            if not w > 0:
                raise ValueError("kernel width must be positive")
            self.ard = False
            self.width: float | tuple[float, ...] = w
            # exp(-gain |x - x'|²): the one constant the isotropic hot path needs.
            self.gain = 1.0 / (2.0 * w**2 * self.in_dim)
            self.scale: np.ndarray | None = None
        else:
            ws = np.asarray(width, dtype=float)
            if ws.ndim != 1 or len(ws) != self.in_dim:
                raise ValueError(
                    f"ARD kernel width needs one length scale per input dimension: got shape "
                    f"{ws.shape} for in_dim {self.in_dim}"
                )
            if not (np.all(np.isfinite(ws)) and np.all(ws > 0)):
                raise ValueError(f"kernel widths must be positive and finite, got {ws.tolist()}")
            self.ard = True
            self.width = tuple(float(a) for a in ws)
            self.gain = 1.0
            # exp(-|s ⊙ (x - x')|²) with s_j = 1 / (w_j √(2d)): inputs are pre-scaled once per
            # call, after which ARD costs what the isotropic kernel does.
            self.scale = 1.0 / (ws * np.sqrt(2.0 * self.in_dim))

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
        if self.scale is not None:
            diff *= self.scale
        sq = np.einsum("ij,ij->i", diff, diff)
        sq *= -self.gain
        return np.exp(sq, out=sq)

    def gram(self, A: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
        """The ``(len(A), len(B))`` matrix ``k(a_i, b_j)`` (``B`` defaults to ``A``)."""
        # Imported here: scipy.spatial (with scipy.sparse) is ≈ 6 MB of every learner
        # process's RSS, and only the exact GP and the fits build Gram matrices.
        from scipy.spatial.distance import cdist

        A = np.atleast_2d(A)
        B = A if B is None else np.atleast_2d(B)
        if self.scale is not None:
            A = A * self.scale
            B = B * self.scale
        sq = cdist(A, B, "sqeuclidean")
        sq *= -self.gain
        return np.exp(sq, out=sq)
