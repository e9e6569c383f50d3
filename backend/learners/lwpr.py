"""Locally Weighted Projection Regression (thesis Algorithm 4.3).

Vijayakumar, D'Souza & Schaal (2005), "Incremental online learning in high dimensions",
Neural Computation 17. The update rules follow the paper; where it is silent (numerical
safety heuristics, forgetting schedule, defaults) this follows the behaviour of Klanke,
Vijayakumar & Schaal's LWPR library (2008), which the paper's authors maintain.

The model is a set of receptive fields (RFs). RF ``k`` has a centre ``c_k`` and a distance
metric ``D_k = M_kᵀ M_k`` (``M_k`` upper triangular), and activates on ``x`` with
``w_k = exp(−½ (x − c_k)ᵀ D_k (x − c_k))``. Inside each RF an incremental partial least
squares (PLS) regression runs on the mean-centred inputs: projection ``r`` regresses the
residual target of projection ``r − 1`` on the residual input along direction ``u_r`` and
removes the explained part of the input with ``p_r`` (the "residual chain"). All of it is
kept as exponentially forgotten sufficient statistics, so a point is discarded once absorbed.

Per update and per RF with ``w > 0.001``:

1. weighted means of x and y (``beta0`` is the weighted mean of y),
2. PLS statistics, projections ``U``, reductions ``P`` and slopes ``beta``,
3. optionally (``update_D``) a stochastic gradient step on ``M`` against the RF's
   leave-one-out cross-validation cost (PRESS residuals) plus a smoothness penalty
   ``penalty/d · Σ D_ij²``, with optional incremental delta-bar-delta meta learning of the
   per-element learning rates ``alpha`` (``meta``),
4. a new projection is added when the cross-validated MSE of the last projection is below
   ``add_threshold`` times that of the one before (it still helps) and the last projection
   has seen enough data,
5. forgetting: ``lambda ← tau·lambda + final·(1 − tau)`` from ``init_lambda`` towards
   ``final_lambda``.

Then a new RF is centred on ``x`` if no RF activates above ``w_gen``, and of two RFs that both
activate above ``w_prune`` the narrower (larger trace D) is removed.

Prediction blends the trustworthy RFs' local predictions weighted by activation, or returns
the most active RF's prediction (winner-take-all). An RF predicts only once it is
trustworthy (has seen 2d points). The predictive variance is the paper's confidence bound:
the spread of the local predictions around the blend combined with the RFs' own predictive
variances, ``(Σ w_k (ŷ − ŷ_k)² + Σ w_k σ_k²) / (Σ w_k)²``, where
``σ_k² = (Σ w e_cv² / (Σ w − SSp)) (1 + w_k Σ_r s_r² / SSs2_r)`` (winner: the winner's
``σ_k²``). The confidence is ``confidence_from_variance(var, var_floor, var_prior)`` of the
least certain output: 1 at the noise floor ``var_floor`` (0.1² in unit-scaled targets), 0 at
the prior ``var_prior`` (1, the spread of an unknown [-1, 1] target) and wherever no RF is
active. Where RFs are active but none is trustworthy yet, the young RFs' weighted mean target
is returned with confidence ``½ max w`` (``untrusted_fallback``; the library returns 0).

Multi-output: one independent LWPR model per output dimension, sharing nothing, as in
Klanke's library (each output grows, adapts and prunes its own RFs). The RFs of all outputs
are kept in one stack, each tagged with its output, so that one vectorised pass serves every
output (10 actuators cost about as much as one).

Storage: every RF keeps ``d`` projection slots (``d`` = ``in_dim``, the most PLS can use);
slots at or beyond the RF's ``n_reg`` hold their initial values and are masked out. This
padding makes all RFs the same shape, so the update and prediction are vectorised over RFs
and the state saves as plain padded numeric arrays, one per field, one row per RF. The stack
lives in buffers whose capacity doubles, so creating an RF does not copy the others.

Examples
--------
>>> import numpy as np
>>> from backend.learners.lwpr import LWPR
>>> rng = np.random.default_rng(0)
>>> X = rng.uniform(-1, 1, (500, 1))
>>> m = LWPR(1, 1)  # thesis settings: w_gen = 0.2, init_D = 100
>>> m.update_many(X, np.sin(3 * X))
>>> y, conf = m.predict(np.array([0.3]))
>>> bool(abs(y[0] - np.sin(0.9)) < 0.05), conf > 0.9
(True, True)
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from backend.learners.base import (
    Learner,
    LearnerConfig,
    LearnerFormatError,
    confidence_from_variance,
)
from backend.learners.bounds import CONFIG
from backend.learners.registry import register

# Library constants that are not exposed as options there either.
_ACTIVE_W = 0.001  # an RF is updated only above this activation
_MIN_SUM_W = 1e-10  # initial sums of weights (avoids 0/0 on the first update)


class LWPRConfig(LearnerConfig):
    """Hyper-parameters of :class:`LWPR`.

    Defaults are the thesis settings (``w_gen = 0.2``, ``init_D = 100·I``) and, for everything
    the thesis does not state, the defaults of Klanke's LWPR library. Every number is strict,
    finite and in a range the numerics are safe in (``backend/learners/bounds.py``), and
    ``max_rfs`` bounds the model's size whatever the other settings.
    """

    model_config = CONFIG

    w_gen: float = Field(0.2, gt=0.0, lt=1.0)
    """Create an RF at x when every activation is below this (library default 0.1)."""
    w_prune: float = Field(1.0, gt=0.0, le=1.0)
    """Prune one of two RFs that both activate above this; 1.0 (library default) = never."""
    init_D: float = Field(100.0, ge=1e-6, le=1e6)  # noqa: N815 (the library's name)
    """Initial distance metric ``init_D · I`` of a new RF (library default 25)."""
    init_alpha: float = Field(50.0, ge=1e-6, le=1e6)
    """Initial learning rate of every element of M."""
    update_D: bool = True  # noqa: N815 (the library's name)
    """Adapt the distance metric by the leave-one-out cross-validation gradient."""
    diag_only: bool = True
    """Adapt only the diagonal of M (library default); False adapts the full upper triangle."""
    meta: bool = False
    """Incremental delta-bar-delta meta learning of the learning rates alpha."""
    meta_rate: float = Field(250.0, ge=1e-6, le=1e6)
    penalty: float = Field(1e-6, ge=0.0, le=1e6)
    """Smoothness penalty γ on Σ D_ij² (divided by the input dimension, as in the library)."""
    init_lambda: float = Field(0.999, ge=0.5, lt=1.0)
    """Forgetting factor of a new RF (below ½ an RF would forget half of everything a step)."""
    final_lambda: float = Field(0.99999, ge=0.5, lt=1.0)
    tau_lambda: float = Field(0.9999, ge=0.0, lt=1.0)
    init_S2: float = Field(1e-10, ge=1e-12, le=1e6)  # noqa: N815 (the library's name)
    """Initial Σ w s² of a projection (regulariser of its slope)."""
    add_threshold: float = Field(0.5, gt=0.0, le=1.0)
    """Add a projection when MSE_r / MSE_{r−1} of the last two projections is below this."""
    prediction: Literal["blend", "winner"] = "blend"
    """Blend all trustworthy RFs, or use only the most active one."""
    cutoff: float = Field(0.001, ge=0.0, lt=1.0)
    """RFs activating at or below this are ignored in prediction (speed)."""
    untrusted_fallback: bool = True
    """Where no trustworthy RF (one that has seen 2d points) is active, predict the weighted
    mean target of the young active RFs with confidence ½ max w, instead of the library's 0
    with no confidence. Off reproduces the library."""
    var_floor: float = Field(0.01, ge=1e-6, le=1e6)
    """Predictive variance mapped to confidence 1: the noise level of [-1, 1]-scaled targets
    that a demonstration can be expected to have (0.1²)."""
    var_prior: float = Field(1.0, ge=1e-6, le=1e6)
    """Predictive variance mapped to confidence 0: the spread of a [-1, 1]-scaled target that
    nothing is known about. No trustworthy RF at x also gives 0."""
    max_rfs: int = Field(1000, ge=1, le=100_000)
    """Most receptive fields, all outputs together: once there are this many, a point no RF
    covers updates the existing RFs and creates none (each output's first RF is always
    made). Not in the paper or the library, whose models grow without bound; each RF holds
    ``O(d²)`` numbers, ≈ 44 kB at d = 24 (1000 RFs: 44 MB, ≈ 4 ms a 24 → 10 update)."""

    @model_validator(mode="after")
    def _floor_below_prior(self) -> LWPRConfig:
        if not self.var_floor < self.var_prior:  # the confidence map divides by the gap
            raise ValueError(
                f"var_floor ({self.var_floor}) must be below var_prior ({self.var_prior})"
            )
        return self


@dataclass
class _Fields:
    """Receptive fields of all output dimensions, stacked along axis 0 (one row per RF);
    ``out`` says which output's model an RF belongs to.

    ``d`` is the input dimension; ``[:, i, r]`` indexes input ``i`` of projection ``r``.
    """

    out: np.ndarray  # (K,) output dimension the RF belongs to
    c: np.ndarray  # (K, d) centres
    M: np.ndarray  # (K, d, d) upper-triangular Cholesky factor of D
    D: np.ndarray  # (K, d, d) distance metric
    alpha: np.ndarray  # (K, d, d) learning rates of M
    b: np.ndarray  # (K, d, d) log learning rates (meta learning)
    h: np.ndarray  # (K, d, d) meta-learning memory trace
    beta0: np.ndarray  # (K,) weighted mean of y
    mean_x: np.ndarray  # (K, d) weighted mean of x
    var_x: np.ndarray  # (K, d) weighted variance of x
    n_reg: np.ndarray  # (K,) number of projections in use
    beta: np.ndarray  # (K, d) regression slope per projection
    U: np.ndarray  # (K, d, d) projection directions (columns)
    P: np.ndarray  # (K, d, d) input reductions (columns)
    SXresYres: np.ndarray  # (K, d, d) Σ w x_res y_res per projection
    SSs2: np.ndarray  # (K, d) Σ w s²
    SSYres: np.ndarray  # (K, d) Σ w s y_res
    SSXres: np.ndarray  # (K, d, d) Σ w s x_res
    H: np.ndarray  # (K, d) PRESS gradient trace
    r: np.ndarray  # (K, d) PRESS gradient trace
    sum_w: np.ndarray  # (K, d) discounted Σ w per projection
    n_data: np.ndarray  # (K, d) discounted number of points per projection
    lam: np.ndarray  # (K, d) forgetting factor per projection
    sum_e_cv2: np.ndarray  # (K, d) discounted Σ w e_cv² per projection
    sum_e2: np.ndarray  # (K,) discounted Σ w e² (fitted, not cross-validated)
    SSp: np.ndarray  # (K,) sufficient statistic of the confidence bounds
    trustworthy: np.ndarray  # (K,) 1.0 once the RF has seen 2d points

    @classmethod
    def empty(cls, d: int) -> _Fields:
        shapes = {
            1: (0,),
            2: (0, d),
            3: (0, d, d),
        }
        ndim = {
            "out": 1,
            "c": 2,
            "M": 3,
            "D": 3,
            "alpha": 3,
            "b": 3,
            "h": 3,
            "beta0": 1,
            "mean_x": 2,
            "var_x": 2,
            "n_reg": 1,
            "beta": 2,
            "U": 3,
            "P": 3,
            "SXresYres": 3,
            "SSs2": 2,
            "SSYres": 2,
            "SSXres": 3,
            "H": 2,
            "r": 2,
            "sum_w": 2,
            "n_data": 2,
            "lam": 2,
            "sum_e_cv2": 2,
            "sum_e2": 1,
            "SSp": 1,
            "trustworthy": 1,
        }
        return cls(**{f.name: np.zeros(shapes[ndim[f.name]]) for f in fields(cls)})

    @staticmethod
    def names() -> tuple[str, ...]:
        return _FIELD_NAMES

    def __len__(self) -> int:
        return len(self.beta0)

    def take(self, idx: np.ndarray) -> _Fields:
        return _Fields(**{n: getattr(self, n)[idx] for n in self.names()})

    def put(self, idx: np.ndarray, sub: _Fields) -> None:
        for n in self.names():
            getattr(self, n)[idx] = getattr(sub, n)

    def head(self, k: int) -> _Fields:
        """Views of the first ``k`` rows (writes go through to this stack)."""
        return _Fields(**{n: getattr(self, n)[:k] for n in self.names()})

    @staticmethod
    def stack(parts: list[_Fields], capacity: int) -> _Fields:
        """The rows of ``parts`` in order, in new arrays with room for ``capacity`` rows."""
        out = {}
        for n in _FIELD_NAMES:
            arrs = [getattr(p, n) for p in parts]
            k = sum(len(a) for a in arrs)
            buf = np.zeros((max(capacity, k), *arrs[0].shape[1:]))
            buf[:k] = np.concatenate(arrs)
            out[n] = buf
        return _Fields(**out)

    def nbytes(self) -> int:
        return sum(getattr(self, n).nbytes for n in self.names())


_FIELD_NAMES = tuple(f.name for f in fields(_Fields))


def _project(xmz: np.ndarray, U: np.ndarray, P: np.ndarray, mask: np.ndarray):
    """PLS projections ``s`` (K, d) of mean-centred inputs ``xmz`` (K, d) and the residual
    input ``xres`` (K, d, d) that entered each projection; masked slots get ``s = 0``."""
    K, d = xmz.shape
    s = np.zeros((K, d))
    xres = np.empty((K, d, d))
    xr = xmz.copy()
    for k in range(d):
        xres[:, :, k] = xr
        s[:, k] = np.einsum("ki,ki->k", U[:, :, k], xr)
        xr -= P[:, :, k] * s[:, k : k + 1]
    s *= mask
    return s, xres


def _last(a: np.ndarray, n_reg: np.ndarray) -> np.ndarray:
    """The value of the last used projection, ``a[k, n_reg[k] − 1]``."""
    return a[np.arange(len(a)), n_reg.astype(int) - 1]


class _Rules:
    """The LWPR update rules, applied to a stack of receptive fields (vectorised over RFs)."""

    def __init__(self, d: int, cfg: LWPRConfig) -> None:
        self.d = d
        self.cfg = cfg
        self._triu = np.eye(d) if cfg.diag_only else np.triu(np.ones((d, d)))

    def new_rf(self, x: np.ndarray, y: float, out: int, template: _Fields | None) -> _Fields:
        """A new RF centred on ``x`` with offset ``y``; it copies the metric of ``template``
        (a one-row stack) when one is given."""
        d, cfg = self.d, self.cfg
        n_reg = 2 if d > 1 else 1
        init_cols = (np.arange(d) < n_reg).astype(float)
        if template is None:
            M = np.sqrt(cfg.init_D) * np.eye(d)
            alpha = np.full((d, d), cfg.init_alpha)
        else:
            # A neighbour that already adapted its metric is a better start than init_D.
            M = template.M[0].copy()
            alpha = template.alpha[0].copy()
        eye = np.eye(d)
        rf = {
            "out": float(out),
            "c": x,
            "M": M,
            "D": M.T @ M,
            "alpha": alpha,
            "b": np.triu(np.log(alpha + 1e-10)),
            "h": np.zeros((d, d)),
            "beta0": y,
            "mean_x": x,
            "var_x": np.zeros(d),
            "n_reg": float(n_reg),
            "beta": np.zeros(d),
            "U": eye,
            "P": eye,
            "SXresYres": np.zeros((d, d)),
            "SSs2": np.full(d, cfg.init_S2),
            "SSYres": np.zeros(d),
            "SSXres": np.zeros((d, d)),
            "H": np.zeros(d),
            "r": np.zeros(d),
            "sum_w": np.full(d, _MIN_SUM_W),
            "n_data": init_cols * _MIN_SUM_W,
            "lam": np.full(d, cfg.init_lambda),
            "sum_e_cv2": np.zeros(d),
            "sum_e2": 0.0,
            "SSp": 0.0,
            "trustworthy": 0.0,
        }
        return _Fields(**{n: np.asarray(v, dtype=float)[None] for n, v in rf.items()})

    def update_fields(self, f: _Fields, x: np.ndarray, y: np.ndarray, w: np.ndarray) -> None:
        """Steps 1-5 of the module docstring for the active RFs ``f`` (any outputs; ``y`` is
        each RF's own target)."""
        cfg, d = self.cfg, self.d
        mask = np.arange(d)[None, :] < f.n_reg[:, None]
        wc = w[:, None]

        # 1. weighted means
        swl = (f.sum_w[:, 0] * f.lam[:, 0])[:, None]
        f.mean_x = (swl * f.mean_x + wc * x) / (swl + wc)
        f.var_x = (swl * f.var_x + wc * (x - f.mean_x) ** 2) / (swl + wc)
        f.beta0 = (swl[:, 0] * f.beta0 + w * y) / (swl[:, 0] + w)
        xmz = x - f.mean_x
        ymz = y - f.beta0

        # 2. PLS regression: residual chain, then sufficient statistics
        s, xres = _project(xmz, f.U, f.P, mask)
        yres = ymz[:, None] - np.cumsum(f.beta * s, axis=1)
        e_cv_all = yres  # errors before this point is absorbed (leave-one-out)
        ytarget = np.concatenate([ymz[:, None], yres[:, :-1]], axis=1)
        lam = f.lam
        m3 = mask[:, None, :]
        # Projection directions forget more slowly than the regression statistics.
        lam_slow = 0.9 + 0.1 * lam
        SXY = f.SXresYres * lam_slow[:, None, :] + w[:, None, None] * ytarget[:, None, :] * xres
        f.SXresYres = np.where(m3, SXY, f.SXresYres)
        unorm = np.sqrt(np.sum(f.SXresYres**2, axis=1))
        norm_ok = np.all((unorm > 1e-12) | ~mask, axis=1)
        U_new = f.SXresYres / np.where(unorm > 1e-12, unorm, 1.0)[:, None, :]
        f.U = np.where(m3 & norm_ok[:, None, None], U_new, f.U)
        f.SSs2 = np.where(mask, lam * f.SSs2 + wc * s**2, f.SSs2)
        f.SSYres = np.where(mask, lam * f.SSYres + wc * ytarget * s, f.SSYres)
        SSX = lam[:, None, :] * f.SSXres + w[:, None, None] * s[:, None, :] * xres
        f.SSXres = np.where(m3, SSX, f.SSXres)
        inv_s2 = 1.0 / f.SSs2
        f.beta = np.where(mask, f.SSYres * inv_s2, f.beta)
        f.P = np.where(m3, f.SSXres * inv_s2[:, None, :], f.P)
        f.SSp = _last(lam, f.n_reg) * f.SSp + w**2 * np.sum(s**2 * inv_s2, axis=1)

        s, _ = _project(xmz, f.U, f.P, mask)
        self._mute_young_projection(f, s)
        e = ymz - np.sum(f.beta * s, axis=1)
        e_cv = _last(e_cv_all, f.n_reg)
        ok_err = f.n_data[:, 0] * (1.0 - f.lam[:, 0]) > 0.1
        f.sum_e_cv2 = np.where(
            mask & ok_err[:, None], f.sum_e_cv2 * lam + wc * e_cv_all**2, f.sum_e_cv2
        )
        f.sum_e2 = np.where(ok_err, f.sum_e2 * _last(lam, f.n_reg) + w * e**2, f.sum_e2)
        f.trustworthy = np.maximum(f.trustworthy, (f.n_data[:, 0] > 2 * d).astype(float))

        # 3. distance metric
        if cfg.update_D:
            self._update_metric(f, x, w, s, e, e_cv, mask)

        # 4. projections
        if d > 1:
            self._maybe_add_projection(f)
        mask = np.arange(d)[None, :] < f.n_reg[:, None]

        # 5. discounted counts and the forgetting schedule
        f.sum_w = np.where(mask, f.sum_w * f.lam + wc, f.sum_w)
        f.n_data = np.where(mask, f.n_data * f.lam + 1.0, f.n_data)
        lam_next = cfg.tau_lambda * f.lam + cfg.final_lambda * (1.0 - cfg.tau_lambda)
        f.lam = np.where(mask, lam_next, f.lam)

    def _mute_young_projection(self, f: _Fields, s: np.ndarray) -> None:
        # A projection trained on fewer than 2d points does not predict yet (library heuristic).
        young = _last(f.n_data, f.n_reg) <= 2 * self.d
        rows = np.flatnonzero(young)
        s[rows, f.n_reg[rows].astype(int) - 1] = 0.0

    def _update_metric(
        self,
        f: _Fields,
        x: np.ndarray,
        w: np.ndarray,
        s: np.ndarray,
        e: np.ndarray,
        e_cv: np.ndarray,
        mask: np.ndarray,
    ) -> None:
        """One stochastic gradient step of the leave-one-out cost on M (paper §2.3)."""
        cfg, d = self.cfg, self.d
        dok = (f.n_data > 0.1 / (1.0 - f.lam)) & mask
        rows = np.flatnonzero(dok[:, 0])
        if len(rows) == 0:
            return
        g = f.take(rows)
        w, s, e, e_cv, dok = w[rows], s[rows], e[rows], e_cv[rows], dok[rows].astype(float)
        penalty = cfg.penalty / d
        tri = self._triu[None]
        n_reg = g.n_reg

        e2, e_cv2 = e**2, e_cv**2
        h = w * np.sum(s**2 / g.SSs2 * dok, axis=1)
        W = g.sum_w[:, 0] * g.lam[:, 0] + w
        E = _last(g.sum_e_cv2, n_reg)
        # Damps the step while the fitted error is far below the CV error (library heuristic).
        tm = np.minimum(1.0, (g.sum_e2 / (E + 1e-10)) ** 4)

        Ps = s / g.SSs2 * dok
        Pse = Ps * e[:, None]
        dJ1dw = (
            -E / W**2
            + (e_cv2 - np.sum(2 * Pse * g.H, axis=1) - np.sum(2 * Ps**2 * g.r, axis=1)) / W
        )

        dx = x - g.c
        Mdx = np.einsum("kij,kj->ki", g.M, dx)
        dqdM = 2.0 * Mdx[:, :, None] * dx[:, None, :]  # dq/dM_nm = 2 (M dx)_n dx_m
        dwdq = -0.5 * w  # Gaussian kernel
        dwdM = tri * dwdq[:, None, None] * dqdM
        dJ2dM = tri * 4.0 * penalty * (g.M @ g.D)
        k3 = (w / W)[:, None, None]
        dJdM = dwdM * dJ1dw[:, None, None] + k3 * dJ2dM
        tm3 = tm[:, None, None]

        if cfg.meta:
            ddwdqdq = 0.25 * w
            ddwdMdM = tri * (
                ddwdqdq[:, None, None] * dqdM**2 + 2.0 * dwdq[:, None, None] * dx[:, None, :] ** 2
            )
            rownorm2 = np.sum(g.M**2, axis=2)[:, :, None]
            diagD = np.diagonal(g.D, axis1=1, axis2=2)[:, None, :]
            ddJ2dMdM = tri * 2.0 * penalty * (2.0 * diagD + 2.0 * rownorm2 + 2.0 * g.M**2)
            sPse = np.sum(s * Pse, axis=1)[:, None]
            dJ1J1dwdw = (
                -e_cv2 / W**2
                - 2.0 / W * np.sum((-Pse / W[:, None] - 2.0 * Ps * sPse) * g.H, axis=1)
                + 2.0 / W * e2 * h / w
                - (e_cv2 - 2.0 * np.sum(Pse * g.H, axis=1)) / W**2
                + E / W**3
            )
            dJJdMdM = (
                ddwdMdM * dJ1dw[:, None, None] + dwdM**2 * dJ1J1dwdw[:, None, None] + k3 * ddJ2dMdM
            )
            step = np.clip(cfg.meta_rate * tm3 * dJdM * g.h, -0.1, 0.1)
            g.b = np.clip(g.b - step, -10.0, 10.0)
            g.alpha = np.exp(g.b)
            decay = np.maximum(0.0, 1.0 - g.alpha * dJJdMdM * tm3)
            g.h = g.h * decay - g.alpha * dJdM * tm3

        maxM = np.max(np.abs(g.M), axis=(1, 2))[:, None, None]
        delta = g.alpha * dJdM * tm3
        # A step larger than a tenth of M is refused and the rate halved (library heuristic).
        big = delta > 0.1 * maxM
        g.alpha = np.where(big, g.alpha / 2.0, g.alpha)
        delta = np.where(big, 0.0, delta)
        g.M = g.M - delta
        g.D = np.einsum("kji,kjl->kil", g.M, g.M)

        scale_H = (w / (1.0 - h) * e_cv * tm)[:, None]
        scale_r = (w**2 * e_cv2 / (1.0 - h) * tm)[:, None]
        g.H = np.where(dok > 0, g.lam * g.H + scale_H * s, g.H)
        g.r = np.where(dok > 0, g.lam * g.r + scale_r * s**2, g.r)
        f.put(rows, g)

    def _maybe_add_projection(self, f: _Fields) -> None:
        cfg, d = self.cfg, self.d
        k = np.arange(len(f))
        nr = f.n_reg.astype(int)
        last, prev = nr - 1, nr - 2
        mse_last = f.sum_e_cv2[k, last] / f.sum_w[k, last] + 1e-10
        mse_prev = f.sum_e_cv2[k, prev] / f.sum_w[k, prev] + 1e-10
        grow = (
            (nr < d)
            & (mse_last / mse_prev < cfg.add_threshold)
            & (f.n_data[k, last] / f.n_data[:, 0] > 0.99)
            & (f.n_data[k, last] * (1.0 - f.lam[k, last]) > 0.5)
        )
        if np.any(grow):
            # The new slot already holds its initial statistics (padding), so growing is
            # just unmasking it.
            f.n_reg = np.where(grow, f.n_reg + 1, f.n_reg)
            f.SSp = np.where(grow, 0.0, f.SSp)

    def local(self, f: _Fields, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local predictions and predictive variances of the (trustworthy) RFs ``f`` at
        ``x``, which activate them with ``w``."""
        mask = np.arange(self.d)[None, :] < f.n_reg[:, None]
        s, _ = _project(x - f.mean_x, f.U, f.P, mask)
        self._mute_young_projection(f, s)
        yk = np.sum(f.beta * s, axis=1) + f.beta0
        dof = np.maximum(_last(f.sum_w, f.n_reg) - f.SSp, 1e-10)
        var = _last(f.sum_e_cv2, f.n_reg) / dof * (1.0 + w * np.sum(s**2 / f.SSs2, axis=1))
        return yk, var


@register
class LWPR(Learner):
    """Locally weighted projection regression, one independent model per output.

    The RFs of all outputs live in one stack (``rf_``, with each RF's output in ``rf_.out``)
    so that one vectorised pass updates or queries every output's model; an RF only ever
    sees and predicts its own output, so the models share nothing.

    Parameters
    ----------
    in_dim, out_dim
        Input and output dimensions (inputs expected scaled to about [-1, 1]).
    config
        :class:`LWPRConfig`; defaults are the thesis settings.
    seed
        Unused (LWPR is deterministic); kept for the common interface.
    """

    kind: ClassVar[str] = "lwpr"
    Config: ClassVar[type[LWPRConfig]] = LWPRConfig
    config: LWPRConfig

    def reset(self) -> None:
        self.rules_ = _Rules(self.in_dim, self.config)
        self.rf_ = _Fields.empty(self.in_dim)
        self.n_pruned_ = [0] * self.out_dim
        self.n_seen_ = 0

    # The RF stack lives in buffers with spare rows (capacity doubles when full), so that
    # creating an RF, which in high dimensions happens on most updates, does not copy every
    # RF; ``rf_`` is a view of the used rows.
    @property
    def rf_(self) -> _Fields:
        """All receptive fields (views into the buffers)."""
        return self._view

    @rf_.setter
    def rf_(self, fields_: _Fields) -> None:
        self._buf = fields_
        self._k = len(fields_)
        self._view = fields_.head(self._k)

    def _append_rfs(self, new: list[_Fields]) -> None:
        k, m = self._k, len(new)
        if k + m > len(self._buf):
            grown = min(max(2 * len(self._buf), 8), self.config.max_rfs)  # never past the cap
            self._buf = _Fields.stack([self._view], max(grown, k + m))
        for i, f in enumerate(new):
            self._buf.put(np.array([k + i]), f)
        self._k = k + m
        self._view = self._buf.head(self._k)

    def _delete_rfs(self, idx: list[int]) -> None:
        keep = np.ones(self._k, dtype=bool)
        keep[idx] = False
        kept = self._view.take(np.flatnonzero(keep))
        self._buf = _Fields.stack([kept], len(self._buf))
        self._k = len(kept)
        self._view = self._buf.head(self._k)

    # -- update ----------------------------------------------------------------------------
    def activations(self, x: np.ndarray) -> np.ndarray:
        """Activation of every RF (all outputs) at ``x``."""
        dx = x - self.rf_.c
        return np.exp(-0.5 * np.einsum("ki,kij,kj->k", dx, self.rf_.D, dx))

    def _update(self, x: np.ndarray, y: np.ndarray) -> None:
        cfg, rf = self.config, self.rf_
        w_all = self.activations(x)
        out = rf.out.astype(int)
        idx = np.flatnonzero(w_all > _ACTIVE_W)
        if len(idx):
            sub = rf.take(idx)
            self.rules_.update_fields(sub, x, y[out[idx]], w_all[idx])
            rf.put(idx, sub)

        new: list[_Fields] = []
        prune: list[int] = []
        for j in range(self.out_dim):
            mine = np.flatnonzero(out == j)
            if len(mine) == 0:  # the first point of output j only creates its first RF
                new.append(self.rules_.new_rf(x, float(y[j]), j, None))
                continue
            order = mine[np.argsort(w_all[mine])]
            best = int(order[-1])
            if w_all[best] <= cfg.w_gen and self._k + len(new) < cfg.max_rfs:
                trusted = w_all[best] > 0.1 * cfg.w_gen and rf.trustworthy[best] > 0
                template = rf.take(np.array([best])) if trusted else None
                new.append(self.rules_.new_rf(x, float(y[j]), j, template))
            if len(order) > 1 and w_all[order[-2]] > cfg.w_prune:
                a, b = int(order[-1]), int(order[-2])
                prune.append(a if np.trace(rf.D[a]) > np.trace(rf.D[b]) else b)
                self.n_pruned_[j] += 1
        if new:
            self._append_rfs(new)
        if prune:
            self._delete_rfs(prune)

    # -- prediction ------------------------------------------------------------------------
    def _predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        y, var = self._predict_var(x, self.config.prediction == "winner")
        return y, self._confidence(var)

    def local(self, x: np.ndarray, j: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Activations, local predictions and local predictive variances of output ``j``'s
        trustworthy RFs that activate above the cutoff at ``x``."""
        xv = self._check(x, self.in_dim, "x")
        w = self.activations(xv)
        sel = np.flatnonzero(
            (w > self.config.cutoff) & (self.rf_.trustworthy > 0) & (self.rf_.out == j)
        )
        yk, var = self.rules_.local(self.rf_.take(sel), xv, w[sel])
        return w[sel], yk, var

    def _predict_var(self, x: np.ndarray, winner: bool) -> tuple[np.ndarray, np.ndarray]:
        """Prediction and predictive variance per output (inf where no RF is active)."""
        cfg, rf = self.config, self.rf_
        y = np.zeros(self.out_dim)
        var = np.full(self.out_dim, np.inf)
        if len(rf) == 0:
            return y, var
        w_all = self.activations(x)
        active = w_all > cfg.cutoff
        sel = np.flatnonzero(active & (rf.trustworthy > 0))
        w = w_all[sel]
        out = rf.out[sel].astype(int)
        yk, vk = self.rules_.local(rf.take(sel), x, w)
        n = self.out_dim
        if winner:
            # Per output, the most active trustworthy RF: sort by (output, activation).
            order = np.lexsort((w, out))
            last = np.flatnonzero(np.r_[out[order][1:] != out[order][:-1], True])
            win = order[last]
            y[out[win]] = yk[win]
            var[out[win]] = vk[win]
        else:
            sw = np.bincount(out, weights=w, minlength=n)
            has = sw > 0
            y[has] = np.bincount(out, weights=w * yk, minlength=n)[has] / sw[has]
            spread = (
                np.bincount(out, weights=w * vk, minlength=n)
                + np.bincount(out, weights=w * yk**2, minlength=n)
                - sw * y**2
            )
            var[has] = np.abs(spread[has]) / sw[has] ** 2
        if cfg.untrusted_fallback:
            self._untrusted(w_all, active, y, var)
        return y, var

    def _untrusted(self, w_all: np.ndarray, active: np.ndarray, y: np.ndarray, var: np.ndarray):
        """Fallback for outputs with no trustworthy RF active (Klanke's library returns 0
        there): the activation-weighted mean target ``beta0`` of that output's active young
        RFs, i.e. what was demonstrated nearby, with a variance that maps to confidence
        ``½ max w``. No RF active at all: 0 with infinite variance."""
        cfg, rf = self.config, self.rf_
        lost = np.flatnonzero(~np.isfinite(var))
        for j in lost:
            mine = active & (rf.out == j)
            if not np.any(mine):
                continue
            w = w_all[mine]
            y[j] = np.sum(w * rf.beta0[mine]) / np.sum(w)
            var[j] = cfg.var_prior - 0.5 * np.max(w) * (cfg.var_prior - cfg.var_floor)

    def _confidence(self, var: np.ndarray) -> float:
        # The least certain output decides: a controller is only as good as its worst dim.
        v = float(np.max(var))
        if not np.isfinite(v):
            return 0.0
        return float(confidence_from_variance(v, self.config.var_floor, self.config.var_prior))

    def predict_with(self, x: np.ndarray, mode: Literal["blend", "winner"]) -> tuple:
        """Prediction, confidence and predictive variance per output for one input, blended
        or winner-take-all regardless of ``config.prediction``."""
        if mode not in ("blend", "winner"):
            raise ValueError(f"mode must be 'blend' or 'winner', not {mode!r}")
        xv = self._check(x, self.in_dim, "x")
        y, var = self._predict_var(xv, mode == "winner")
        return y, self._confidence(var), var

    # -- structure -------------------------------------------------------------------------
    def rfs(self, j: int = 0) -> _Fields:
        """A copy of output ``j``'s receptive fields (for inspection)."""
        return self.rf_.take(np.flatnonzero(self.rf_.out == j))

    def num_rfs(self) -> list[int]:
        """Number of receptive fields per output dimension."""
        return np.bincount(self.rf_.out.astype(int), minlength=self.out_dim).tolist()

    def num_projections(self) -> list[np.ndarray]:
        """Projections in use by each RF, per output dimension."""
        return [self.rf_.n_reg[self.rf_.out == j].astype(int) for j in range(self.out_dim)]

    # -- persistence -----------------------------------------------------------------------
    def _state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        arrays = {n: getattr(self.rf_, n) for n in _Fields.names()}
        return {"n_pruned": list(self.n_pruned_)}, arrays

    def _set_state(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        try:
            vals = {n: np.asarray(arrays[n], dtype=float) for n in _Fields.names()}
        except KeyError as exc:
            raise LearnerFormatError(f"LWPR state lacks {exc}") from exc
        empty = _Fields.empty(self.in_dim)
        K = len(vals["beta0"])
        for n, v in vals.items():
            if v.shape != (K, *getattr(empty, n).shape[1:]) or not np.all(np.isfinite(v)):
                raise LearnerFormatError(f"LWPR state array {n} has shape {v.shape}")
        out, n_reg = vals["out"], vals["n_reg"]
        if np.any((out < 0) | (out >= self.out_dim) | (out != np.round(out))):
            raise LearnerFormatError("LWPR state has RFs of unknown outputs")
        if np.any((n_reg < 1) | (n_reg > self.in_dim) | (n_reg != np.round(n_reg))):
            raise LearnerFormatError("LWPR state has impossible projection counts")
        pruned = meta.get("n_pruned", [0] * self.out_dim)
        if not isinstance(pruned, list) or len(pruned) != self.out_dim:
            raise LearnerFormatError("LWPR state has a bad pruning count")
        self.rf_ = _Fields(**vals)
        self.n_pruned_ = [int(p) for p in pruned]

    def introspect(self) -> dict[str, Any]:
        rfs = self.num_rfs()
        return {
            "points_seen": self.n_seen_,
            "memory_bytes": self.rf_.nbytes(),  # learned state; buffers hold up to 2x
            "receptive_fields": int(sum(rfs)),
            "receptive_fields_per_output": rfs,
            "mean_projections": float(np.mean(self.rf_.n_reg)) if len(self.rf_) else 0.0,
            "pruned": int(sum(self.n_pruned_)),
        }
