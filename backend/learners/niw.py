"""Normal-Inverse-Wishart input gate: a Gaussian with its mean and covariance integrated out.

ROGER gates each expert in input space with a Gaussian whose parameters carry a conjugate
Normal-Inverse-Wishart prior (thesis §4.1.1, eq. 4.5-4.8). Only sufficient statistics are kept:
the count ``n``, the posterior location ``μ_n`` and a lower Cholesky factor ``L`` of the
posterior scale matrix ``Λ_n``. The posterior predictive of a new input is a multivariate
Student-t with ``ν_n − D + 1`` degrees of freedom, location ``μ_n`` and scale
``Λ_n (κ_n + 1) / (κ_n (ν_n − D + 1))``.

Adding a point is the rank-one update ``Λ ← Λ + κ/(κ+1) (x − μ)(x − μ)ᵀ`` of the recursive
form of eq. 4.8 (the batch form summed one point at a time). :func:`add_point` forms
``LLᵀ + vvᵀ`` and refactorises it with LAPACK (two compiled calls per gate, where the
column-by-column :func:`cholupdate` loop cost ~25 numpy operations per input dimension);
removing a point (for Gibbs refinement) is the :func:`cholupdate` downdate. Each
gate also keeps ``L⁻¹`` (LAPACK ``dtrtri`` of the factor, refreshed whenever it changes), so
the Mahalanobis term of the Student-t is one batched matrix-vector product over all gates of
a tick (:func:`student_t_logpdf`) instead of a forward substitution looping over ``D``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg.blas import dsyrk
from scipy.linalg.lapack import dpotrf, dtrtri
from scipy.special import gammaln


class NIWPrior:
    """Hyper-parameters ``(μ0, κ0, Λ0, ν0)`` of the Normal-Inverse-Wishart prior.

    Parameters
    ----------
    dim : int
        Input dimension ``D``.
    kappa0 : float
        Prior pseudo-count of the mean (``κ0 > 0``).
    nu0 : float
        Prior degrees of freedom; must exceed ``D − 1`` so that the prior predictive is a
        proper Student-t (its dof ``ν0 − D + 1`` is then positive).
    lambda0 : float or ndarray
        Prior scale matrix ``Λ0``: a positive scalar means ``lambda0 · I``.
    mu0 : ndarray, optional
        Prior mean (default the origin, the centre of the unit-scaled input space).

    Examples
    --------
    >>> prior = NIWPrior(2, kappa0=0.1, nu0=3.0, lambda0=1.0)
    >>> gate = NIWGate(prior)
    >>> gate.add(np.array([0.2, -0.1]))
    >>> bool(gate.logpdf(np.array([0.2, -0.1])) > gate.logpdf(np.ones(2)))
    True
    """

    def __init__(
        self,
        dim: int,
        kappa0: float,
        nu0: float,
        lambda0: float | np.ndarray = 1.0,
        mu0: np.ndarray | None = None,
    ) -> None:
        if dim < 1:
            raise ValueError("dim must be positive")
        if not kappa0 > 0:
            raise ValueError("kappa0 must be positive")
        if not nu0 > dim - 1:
            raise ValueError(f"nu0 must exceed D - 1 = {dim - 1}, got {nu0}")
        lam = np.asarray(lambda0, dtype=float)
        if lam.ndim == 0:
            if not lam > 0:
                raise ValueError("lambda0 must be positive")
            lam = float(lam) * np.eye(dim)
        if lam.shape != (dim, dim) or not np.allclose(lam, lam.T):
            raise ValueError("lambda0 must be a positive scalar or a symmetric D×D matrix")
        try:
            chol = np.linalg.cholesky(lam)
        except np.linalg.LinAlgError:
            raise ValueError("lambda0 must be positive definite") from None
        mu = np.zeros(dim) if mu0 is None else np.asarray(mu0, dtype=float).reshape(-1)
        if mu.shape != (dim,):
            raise ValueError(f"mu0 must have {dim} values")
        self.dim = int(dim)
        self.kappa0 = float(kappa0)
        self.nu0 = float(nu0)
        self.lambda0 = lam
        self.mu0 = mu
        self.chol0 = chol
        self.inv0 = _tri_inverse(chol)
        self.logdet0 = 2.0 * float(np.sum(np.log(np.diag(chol))))


def _tri_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of a lower triangular factor whose upper part is zero (LAPACK ``dtrtri``, which
    leaves that zero upper part as it is)."""
    inv, info = dtrtri(L, lower=1)
    if info != 0:
        raise ValueError("singular scale factor")
    return inv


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
    inv : ndarray, shape (D, D)
        ``L⁻¹`` (lower triangular), kept in step with ``chol``.
    """

    __slots__ = ("chol", "inv", "logdet", "mu", "n", "prior")

    def __init__(self, prior: NIWPrior) -> None:
        self.prior = prior
        self.n = 0
        self.mu = prior.mu0.copy()
        self.chol = prior.chol0.copy()
        self.inv = prior.inv0.copy()
        self.logdet = prior.logdet0

    def set_factor(self, chol: np.ndarray) -> None:
        """Adopt ``chol`` (lower triangular, zero above the diagonal) as the factor of
        ``Λ_n``; ``logdet`` and ``inv`` follow it."""
        self.chol = chol
        self.inv = _tri_inverse(chol)
        self.logdet = 2.0 * float(np.log(chol.diagonal()).sum())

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
        g.inv = self.inv.copy()
        g.logdet = self.logdet
        return g

    def add(self, x: np.ndarray) -> None:
        """Absorb one input (rank-one update of ``Λ_n``, see :func:`add_point`)."""
        add_point([self], x)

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
        self.set_factor(work)
        self.mu = (kappa * self.mu - x) / (kappa - 1.0)
        self.n -= 1

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Posterior predictive log density of one input ``(D,)`` or of rows ``(M, D)``."""
        X = np.atleast_2d(x)
        out = student_t_logpdf(X[:, None, :], [self])[:, 0]
        return out if np.ndim(x) > 1 else out[0]


def add_point(gates: Sequence[NIWGate], x: np.ndarray) -> None:
    """Absorb the same input into several distinct gates at once (ROGER updates up to one
    gate per surviving particle every tick).

    ``Λ ← LLᵀ + vvᵀ`` with ``v = √(κ/(κ+1)) (x − μ)``, formed by one BLAS ``dsyrk`` of
    ``[L v]`` and refactorised by LAPACK ``dpotrf``; ``L⁻¹`` by ``dtrtri``. O(D³) per gate in
    compiled code, which for the input dimensions here (D ≤ 24-ish) is far cheaper than the
    O(D²) :func:`cholupdate`, whose column loop runs in Python; both are backward stable.
    """
    if len(gates) == 0:
        return
    if len({id(g) for g in gates}) != len(gates):
        raise ValueError("add_point needs distinct gates")
    D = x.shape[0]
    B = np.empty((D, D + 1), order="F")  # [L v]: B Bᵀ = LLᵀ + vvᵀ in one dsyrk
    for g in gates:
        kappa = g.kappa
        d = x - g.mu
        B[:, :D] = g.chol
        np.multiply(d, math.sqrt(kappa / (kappa + 1.0)), out=B[:, D])
        L, info = dpotrf(dsyrk(1.0, B, lower=1), lower=1, clean=1)
        if info != 0:
            raise ValueError("scale matrix lost definiteness")  # rounding only; never seen
        g.set_factor(L)
        g.mu = g.mu + d / (kappa + 1.0)
        g.n += 1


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
    n = np.fromiter((g.n for g in gates), dtype=float, count=G)
    logdet = np.fromiter((g.logdet for g in gates), dtype=float, count=G)
    mu = np.stack([g.mu for g in gates])
    inv = np.stack([g.inv for g in gates])
    resid = np.asarray(X, dtype=float) - mu  # (..., G, D)
    # z = L⁻¹ (x − μ) per gate (and input): one batched product.
    z = np.einsum("gij,...gj->...gi", inv, resid)
    return _student_t(gates[0].prior, n, logdet, np.einsum("...d,...d->...", z, z))


def _student_t(
    prior: NIWPrior, n: np.ndarray, logdet: np.ndarray, maha_lambda: np.ndarray
) -> np.ndarray:
    """The Student-t log density from each gate's count, ``log |Λ|`` and ``‖L⁻¹(x − μ)‖²``."""
    D = prior.dim
    kappa = prior.kappa0 + n
    dof = prior.nu0 + n - D + 1.0
    # Scale B = Λ (κ+1)/(κ dof):  (x−μ)ᵀB⁻¹(x−μ) = κ dof/(κ+1) · ‖L⁻¹(x−μ)‖².
    ratio = (kappa + 1.0) / (kappa * dof)
    maha = maha_lambda / (ratio * dof)
    logdet_b = logdet + D * np.log(ratio)
    const = gammaln(0.5 * (dof + D)) - gammaln(0.5 * dof) - 0.5 * D * np.log(dof * np.pi)
    return const - 0.5 * logdet_b - 0.5 * (dof + D) * np.log1p(maha)


class GateBank:
    """Rows of gate statistics in contiguous arrays, so that the densities of one input under
    every gate are a few numpy calls with no gathering of per-gate arrays (ROGER keeps a row
    per live expert and evaluates them all each tick).

    A row holds ``μ`` and ``L⁻¹``, and the parts of the Student-t log density that depend on
    the gate only (its count and ``log |Λ|``: the normaliser with ``log |B|``, the exponent
    ``(ν' + D)/2`` and the Mahalanobis scale), computed by :meth:`store` whenever the gate
    changes; :meth:`logpdf` adds the input's term, in the same operations as
    :func:`student_t_logpdf`. Rows are handed out by :meth:`alloc` and given back by
    :meth:`release` (reused, last released first, so the used rows stay packed at the
    bottom). :meth:`logpdf` scores every row below the high-water mark, released ones
    included (their stale figures are finite and ignored).
    """

    def __init__(self, prior: NIWPrior, rows: int = 16) -> None:
        self.prior = prior
        D = prior.dim
        self.mu = np.zeros((rows, D))
        self.inv = np.zeros((rows, D, D))
        self.n = np.zeros(rows)
        self.head = np.zeros(rows)  # const − ½ log|B|
        self.half = np.ones(rows)  # (dof + D) / 2
        self.scale = np.ones(rows)  # ratio · dof: maha = ‖L⁻¹(x − μ)‖² / scale
        self.top = 0  # rows [0, top) have been handed out at least once
        self._free: list[int] = []

    def alloc(self, gate: NIWGate) -> int:
        """A row holding ``gate``'s statistics."""
        if self._free:
            row = self._free.pop()
        else:
            row = self.top
            if row == len(self.n):
                self._grow(2 * row)
            self.top += 1
        self.store(row, gate)
        return row

    def store(self, row: int, gate: NIWGate) -> None:
        """Refresh ``row`` from ``gate`` (the formulas of :func:`_student_t`)."""
        prior = self.prior
        D = prior.dim
        n = np.array([float(gate.n)])
        kappa = prior.kappa0 + n
        dof = prior.nu0 + n - D + 1.0
        ratio = (kappa + 1.0) / (kappa * dof)
        logdet_b = gate.logdet + D * np.log(ratio)
        const = gammaln(0.5 * (dof + D)) - gammaln(0.5 * dof) - 0.5 * D * np.log(dof * np.pi)
        self.mu[row] = gate.mu
        self.inv[row] = gate.inv
        self.n[row] = gate.n
        self.head[row] = (const - 0.5 * logdet_b)[0]
        self.half[row] = (0.5 * (dof + D))[0]
        self.scale[row] = (ratio * dof)[0]

    def release(self, rows: Sequence[int] | np.ndarray) -> None:
        self._free.extend(int(r) for r in rows)

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Log density of the input ``x`` ``(D,)`` under the gate of each row below ``top``."""
        t = self.top
        resid = x - self.mu[:t]
        z = np.matmul(self.inv[:t], resid[:, :, None])[:, :, 0]
        maha = np.einsum("gd,gd->g", z, z)
        maha /= self.scale[:t]
        return self.head[:t] - self.half[:t] * np.log1p(maha)

    def _grow(self, rows: int) -> None:
        for name in ("mu", "inv", "n", "head", "half", "scale"):
            old = getattr(self, name)
            new = np.ones((rows, *old.shape[1:]))
            new[: len(old)] = old
            setattr(self, name, new)
