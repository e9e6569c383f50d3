"""ROGER's output gate: each expert's joint (x, y) Gaussian, scored as ``St(y | x)``.

Why. ROGER's assignment weight (eq. 4.15) scores a new pair by the expert's input gate
``St(x | gate)`` and its SOGP's predictive ``N(y | SOGP(x))``. Where an expert's SOGP has no
data near ``x`` (a young expert, or any expert in 2-D and up, where the points of the first
ticks are far apart) its predictive is the GP prior, ``N(0, 1 + σ0²)`` on unit-scaled
targets, which accepts every branch of a multimap; the experts that form early then hold a
share of every branch and split the *input* space between them. The output gate gives each
expert a model of its outputs that is informative from its first few points: a Gaussian
over the joint ``(x, y)`` with a Normal-Inverse-Wishart prior (as the input gate,
:mod:`backend.learners.niw`), whose conditional ``St(y | x)`` is a Bayesian linear
regression of the expert's outputs on its inputs with unknown noise. An expert that has
seen a branch at ``y ≈ c`` then rejects a point of another branch wherever it is; an expert
holding two branches pays for their spread in its conditional variance.

Exactness. The input gate is the ``x`` marginal of the joint one when the joint prior is
block-diagonal with the input prior's ``Λ0`` and ``μ0``, the same ``κ0`` and ``ν0 + D_y``
degrees of freedom: the ``x`` block of the joint scatter update is the input gate's update,
and the ``x`` marginal of the joint Student-t has ``ν_n − D − D_y + 1`` degrees of freedom,
which is the input gate's ``ν0 + n − D + 1``. So
``log St(y | x) = log St(x, y | joint) − log St(x | gate)`` exactly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import block_diag
from scipy.special import gammaln

from backend.learners.niw import NIWGate, NIWPrior, student_t_logpdf


class OutputGate:
    """The joint prior and the conditional scorer shared by all of one ROGER's experts.

    Parameters
    ----------
    x_prior : NIWPrior
        The input gates' prior (dimension ``D``).
    out_dim : int
        ``D_y``.
    lambda0_y : float
        Prior scale of the outputs in the joint ``Λ0`` (``lambda0_y · I`` on the output
        block): small means an expert's outputs are expected to be tight around their
        regression line, so a young expert soon rejects another branch.
    """

    def __init__(self, x_prior: NIWPrior, out_dim: int, lambda0_y: float) -> None:
        D = x_prior.dim
        self.in_dim = D
        self.out_dim = int(out_dim)
        lam = block_diag(x_prior.lambda0, float(lambda0_y) * np.eye(self.out_dim))
        mu = np.concatenate([x_prior.mu0, np.zeros(self.out_dim)])
        self.prior = NIWPrior(D + self.out_dim, x_prior.kappa0, x_prior.nu0 + out_dim, lam, mu)
        self.x_prior = x_prior
        self.empty = NIWGate(self.prior)
        self.empty_x = NIWGate(x_prior)

    def new(self) -> NIWGate:
        """An empty joint gate."""
        return NIWGate(self.prior)

    @staticmethod
    def pair(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.concatenate([x, y])

    def cond_logpdf(
        self, x: np.ndarray, y: np.ndarray, joints: list[NIWGate], x_lp: np.ndarray
    ) -> np.ndarray:
        """``log St(y | x)`` under each joint gate; ``x_lp`` are the untempered log densities
        of ``x`` under the matching input gates."""
        if not joints:
            return np.zeros(0)
        return student_t_logpdf(self.pair(x, y), joints) - x_lp

    def empty_cond_logpdf(self, x: np.ndarray, y: np.ndarray) -> float:
        """``log St(y | x)`` of a new, empty expert (the prior predictive)."""
        xy = self.pair(x, y)
        joint = float(student_t_logpdf(xy, [self.empty])[0])
        return joint - float(student_t_logpdf(x, [self.empty_x])[0])


def standardised_sq(y: np.ndarray, mean: np.ndarray, var: float) -> float:
    """``|y − mean|² / var``: a residual in units of the predictive variance."""
    r = y - mean
    return float(r @ r) / var


def noise_scale(zs: float, zn: float, a0: float) -> float:
    """``λ̂ = (a0 + zs) / (a0 + zn)``: an expert's noise scale from its ``zn`` standardised
    squared residuals ``zs`` under an inverse-gamma prior worth ``a0`` of them
    (:func:`calibrated_loglik`)."""
    return (a0 + zs) / (a0 + zn)


def calibrated_loglik(
    y: np.ndarray, mean: np.ndarray, var: float, zs: float, zn: float, a0: float
) -> float:
    """Log density of ``y`` under an expert's predictive with its own noise scale.

    The SOGP's predictive variance ``var`` assumes the configured noise σ0². Each expert
    rescales it by ``λ``, with a conjugate inverse-gamma prior worth ``a0`` standardised
    residuals of 1 (``λ = 1``: the configured noise is right) and the ``zn`` standardised
    squared residuals ``zs`` of the points it absorbed (each scored before it absorbed
    it, so they are honest predictions). Integrating ``λ`` out gives a Student-t with
    ``a0 + zn`` degrees of freedom and scale² ``λ̂ · var``, ``λ̂ = (a0 + zs)/(a0 + zn)``.
    An expert whose noise is larger than configured (a noisy region of a heteroscedastic
    map) stops treating its own noise as a second branch; one whose noise is smaller (an
    ML-II noise fitted to the branches of a multimap, which explains them as noise) stops
    accepting a branch its predictions miss by many of its own noise levels.
    """
    d = len(y)
    nu = a0 + zn
    s2 = noise_scale(zs, zn, a0) * var
    q = standardised_sq(y, mean, s2)
    return float(
        gammaln(0.5 * (nu + d))
        - gammaln(0.5 * nu)
        - 0.5 * d * np.log(nu * np.pi * s2)
        - 0.5 * (nu + d) * np.log1p(q / nu)
    )


def mode_blend(
    means: np.ndarray, var: np.ndarray, prob: np.ndarray, chosen: int, c: float
) -> tuple[np.ndarray, float, int]:
    """The prediction of the mode of ROGER's predictive mixture that expert ``chosen`` is in.

    ``means`` ``(K, D_y)``, ``var`` ``(K,)`` and ``prob`` ``(K,)``: the candidate experts'
    predictive means, variances and choice probabilities at one input. Two experts *agree*
    when their means are within ``c`` standard deviations, ``|μ_j − μ_k|² ≤ c² D_y (v_j + v_k)``.
    Of the experts that agree with the chosen one and are at least as sure, the surest
    (``m``) anchors the mode, and the prediction is the mean of the experts that agree with
    ``m``, weighted by ``prob / var``; its variance is ``m``'s. Returns the mean, the
    variance and ``m``. So the experts of one branch
    split over the input space blend as one GP would, an expert chosen where it has no data
    (GP prior, variance ≈ 1 + σ0²) defers to the sure expert it agrees with, and experts of
    different branches, which disagree, are never averaged.
    """
    d = means.shape[1]

    def agree(k: int) -> np.ndarray:
        return np.sum((means - means[k]) ** 2, axis=1) <= c * c * d * (var + var[k])

    near = agree(chosen) & (var <= var[chosen])
    m = int(np.flatnonzero(near)[np.argmin(var[near])]) if near.any() else chosen
    group = agree(m)
    w = prob[group] / var[group]
    if not np.all(np.isfinite(w)) or w.sum() <= 0:
        return means[m].copy(), float(var[m]), m
    return (w @ means[group]) / w.sum(), float(var[m]), m


class ExpertNoise:
    """One expert's record of its standardised squared residuals, global or local.

    With ``anchors = 0`` it keeps their sum ``zs`` and count ``zn`` (one noise scale for the
    whole expert). With ``anchors = M > 0`` it also keeps up to ``M`` of them with their
    inputs (a reservoir sample: every absorbed point equally likely to be kept, chosen by a
    hash of its index so that no random draw is taken from the learner), and the scale at
    ``x`` is the kernel-weighted average of the anchors near ``x``: a heteroscedastic map's
    noisy region then has a wide predictive where it is noisy and a narrow one where it is
    not, so neither its noise is taken for a second branch nor a branch for noise.
    """

    __slots__ = ("X", "Z", "kept", "zn", "zs")

    def __init__(self, in_dim: int, anchors: int) -> None:
        self.zs = 0.0
        self.zn = 0.0
        self.kept = 0
        self.X = np.zeros((anchors, in_dim))
        self.Z = np.zeros((anchors, 2))  # (sum z over outputs, out_dim) per anchor

    def copy(self) -> ExpertNoise:
        c = ExpertNoise.__new__(ExpertNoise)
        c.zs, c.zn, c.kept = self.zs, self.zn, self.kept
        c.X = self.X.copy()
        c.Z = self.Z.copy()
        return c

    def add(self, x: np.ndarray, z: float, d: int) -> None:
        """Record one point's standardised squared residual ``z`` summed over ``d`` outputs."""
        i = int(self.zn // d) if d else 0  # index of this point among those absorbed
        self.zs += z
        self.zn += d
        M = self.X.shape[0]
        if M == 0:
            return
        if self.kept < M:
            slot = self.kept
            self.kept += 1
        else:
            slot = (i * 2654435761 + 97) % (i + 1)  # Algorithm R with a hash for the draw
            if slot >= M:
                return
        self.X[slot] = x
        self.Z[slot] = (z, d)

    def at(self, x: np.ndarray, kernel: Any) -> tuple[float, float]:
        """``(zs, zn)`` for the noise scale at ``x``: the global sums, or the kernel-weighted
        sums of the anchors (``kernel.vector(X, x)``) when there are any."""
        if self.kept == 0:
            return self.zs, self.zn
        k = kernel.vector(self.X[: self.kept], x)
        Z = self.Z[: self.kept]
        return float(k @ Z[:, 0]), float(k @ Z[:, 1])


def extras_state(
    experts: list[Any], og: OutputGate | None, anchors: int | None, in_dim: int
) -> dict[str, Any]:
    """The arrays that save the experts' output gates and noise records (none when off);
    ``experts`` in the order of ROGER's saved experts."""
    out: dict[str, np.ndarray] = {}
    E = len(experts)
    if og is not None:
        dim = og.prior.dim
        out["joint_mu"] = np.array([e.joint.mu for e in experts]).reshape(E, dim)
        out["joint_chol"] = np.array([e.joint.chol for e in experts]).reshape(E, dim, dim)
    if anchors is not None:
        out.update(noise_state([e.noise for e in experts], anchors, in_dim))
    return out


def noise_state(
    records: list[ExpertNoise], anchors: int, in_dim: int, prefix: str = "noise"
) -> dict[str, np.ndarray]:
    """The arrays that save ``records`` (each with ``anchors`` anchors), named ``prefix_*``."""
    E = len(records)
    return {
        f"{prefix}_sums": np.array([(r.zs, r.zn) for r in records]).reshape(E, 2),
        f"{prefix}_kept": np.array([r.kept for r in records], dtype=np.int64),
        f"{prefix}_X": np.array([r.X for r in records]).reshape(E, anchors, in_dim),
        f"{prefix}_Z": np.array([r.Z for r in records]).reshape(E, anchors, 2),
    }


def restore_noise(
    arrays: dict[str, np.ndarray], count: int, anchors: int, in_dim: int, prefix: str = "noise"
) -> list[ExpertNoise]:
    """The ``count`` records :func:`noise_state` saved; ``ValueError`` for arrays of the wrong
    shape or bad values."""
    sums, kept = arrays[f"{prefix}_sums"], arrays[f"{prefix}_kept"]
    X, Z = arrays[f"{prefix}_X"], arrays[f"{prefix}_Z"]
    if sums.shape != (count, 2) or kept.shape != (count,) or X.shape != (count, anchors, in_dim):
        raise ValueError("noise arrays have the wrong shape")
    if Z.shape != (count, anchors, 2) or kept.dtype.kind != "i":
        raise ValueError("noise arrays have the wrong shape")
    if not all(np.all(np.isfinite(a)) for a in (sums, X, Z)) or np.any(sums < 0):
        raise ValueError("bad noise record")
    if np.any(kept < 0) or np.any(kept > anchors) or np.any(Z < 0):
        raise ValueError("bad noise record")
    out = []
    for j in range(count):
        rec = ExpertNoise(in_dim, anchors)
        rec.zs, rec.zn = float(sums[j, 0]), float(sums[j, 1])
        rec.kept = int(kept[j])
        rec.X = X[j].astype(float)
        rec.Z = Z[j].astype(float)
        out.append(rec)
    return out


def restore_extras(
    experts: list[Any],
    arrays: dict[str, np.ndarray],
    og: OutputGate | None,
    anchors: int | None,
    in_dim: int,
) -> None:
    """Give each expert (in saved order) its output gate and noise record from ``arrays``;
    ``ValueError`` for arrays of the wrong shape or non-finite values."""
    E = len(experts)
    if og is not None:
        dim = og.prior.dim
        mu, chol = arrays["joint_mu"], arrays["joint_chol"]
        if mu.shape != (E, dim) or chol.shape != (E, dim, dim):
            raise ValueError("output gate arrays have the wrong shape")
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(chol))):
            raise ValueError("non-finite output gate")
        if np.any(np.diagonal(chol, axis1=1, axis2=2) <= 0):
            raise ValueError("output gate factors are not positive definite")
        for j, e in enumerate(experts):
            g = og.new()
            g.n = e.gate.n
            g.mu = mu[j].astype(float)
            g.set_factor(np.tril(chol[j]).astype(float))
            e.joint = g
    if anchors is not None:
        for e, rec in zip(experts, restore_noise(arrays, E, anchors, in_dim), strict=True):
            e.noise = rec


__all__ = [
    "ExpertNoise",
    "OutputGate",
    "calibrated_loglik",
    "extras_state",
    "mode_blend",
    "noise_scale",
    "noise_state",
    "restore_extras",
    "restore_noise",
    "standardised_sq",
]
