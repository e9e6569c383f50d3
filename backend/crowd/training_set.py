"""Which demonstrated pairs a crowd policy is trained on: pooled, weighted or filtered by
each demonstrator's data-based reliability (thesis §3.5.1), capped and drawn evenly over
demonstrators and time.

Weights. Every demonstrator ``j`` gets a weight ``w_j`` in [0, 1] from the mode
(:func:`demonstrator_weights`):

``pooled``
    ``w_j = 1`` for everybody (the crowd's data as it came).
``weighted``
    ``w_j = r_j``, their reliability (:mod:`backend.crowd.reliability`: 1 for the better
    half of the crowd, ``1/4`` for one twice as far off in RMS as the median).
``filtered``
    ``w_j = 1`` if ``r_j >= threshold``, else 0 (left out).

A demonstrator without an estimate (too few pairs to be judged) weighs 1 when pooled and 0
otherwise: they cannot be shown reliable. With fewer than two demonstrators there is no
estimate at all and every mode is pooled (the trainer records so).

Quotas. With ``h_j`` pairs of demonstrator ``j`` at hand and a cap of ``n`` points
(:func:`quotas`)::

    a_j = h_j · w_j / max_k w_k          (the share of their pairs the weight allows)
    q_j = ⌊min(a_j, λ · w_j)⌋,            λ the largest with Σ_j q_j ≤ n

(the points the floors leave over go, one each, to the largest remainders, so a binding
cap is filled exactly)

While the cap does not bind, each demonstrator keeps the share ``w_j / max w`` of their
pairs (the same as :func:`~backend.crowd.reliability.resample_by_weight`): weighting changes
the training set even when data is scarce. Once it binds (water-filling), every
demonstrator gets the same number of points per unit of weight, up to what they have: one
prolific demonstrator — or a burst of bad demonstrations — cannot crowd the others out.

Selection (:func:`select`). Demonstrator ``j``'s ``q_j`` points are evenly spaced over their
pairs in logged order (all their sessions, early and late alike); the training set is
returned in logged order, so an online learner sees the stream as it happened.

Pure numpy: no database, no asyncio.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum

import numpy as np

from backend.crowd.reliability import ReliabilityEstimate


class Mode(StrEnum):
    """How demonstrators are combined (module docstring)."""

    POOLED = "pooled"
    WEIGHTED = "weighted"
    FILTERED = "filtered"


def demonstrator_weights(
    mode: Mode | str,
    demonstrators: np.ndarray,
    estimate: ReliabilityEstimate | None,
    threshold: float = 0.5,
) -> dict[int, float]:
    """The weight of each demonstrator id under ``mode`` (module docstring).

    ``estimate`` None (fewer than two demonstrators to judge) pools everybody.
    ``ValueError`` for an unknown mode or a threshold outside (0, 1].
    """
    mode = Mode(mode)
    if not 0 < threshold <= 1:
        raise ValueError("threshold must be in (0, 1]")
    ids = [int(d) for d in np.unique(demonstrators)]
    if mode is Mode.POOLED or estimate is None:
        return dict.fromkeys(ids, 1.0)
    judged = {
        int(d): float(r) for d, r in zip(estimate.demonstrators, estimate.reliability, strict=True)
    }
    if mode is Mode.WEIGHTED:
        return {d: judged.get(d, 0.0) for d in ids}
    return {d: 1.0 if judged.get(d, 0.0) >= threshold else 0.0 for d in ids}


def quotas(held: np.ndarray, weights: np.ndarray, n: int) -> np.ndarray:
    """Points ``q_j`` to draw from each demonstrator (module docstring); ``Σ q_j ≤ n``.

    Parameters
    ----------
    held
        ``(k,)`` pairs each demonstrator has at hand.
    weights
        ``(k,)`` their weights, each in [0, 1].
    n
        The cap (>= 1).
    """
    h = np.asarray(held, dtype=float)
    w = np.asarray(weights, dtype=float)
    if h.shape != w.shape or h.ndim != 1:
        raise ValueError("held and weights must be 1-D of the same length")
    if np.any(h < 0) or np.any(w < 0) or np.any(w > 1) or not np.all(np.isfinite(w)):
        raise ValueError("held must be >= 0 and weights in [0, 1]")
    if n < 1:
        raise ValueError("n must be >= 1")
    if not len(w) or w.max() <= 0:
        return np.zeros(len(w), dtype=np.int64)
    allowed = h * w / w.max()
    eps = 1e-9  # a_j = h_j exactly must not round down
    if np.floor(allowed + eps).sum() <= n:
        return np.floor(allowed + eps).astype(np.int64)

    def total(lam: float) -> float:
        return float(np.floor(np.minimum(allowed, lam * w) + eps).sum())

    # Σ q_j(λ) is non-decreasing in λ: bisect for the largest λ with Σ ≤ n.
    lo, hi = 0.0, float(np.max(allowed[w > 0] / w[w > 0])) + 1.0
    for _ in range(100):
        mid = (lo + hi) / 2
        if total(mid) <= n:
            lo = mid
        else:
            hi = mid
    level = np.minimum(allowed, lo * w)
    q = np.floor(level + eps).astype(np.int64)
    # the floors leave up to one point per demonstrator unused: hand them out by the
    # largest remainder to those who have more to give
    room = n - int(q.sum())
    can = np.flatnonzero(q < np.floor(allowed + eps))
    order = can[np.argsort(-(level[can] - q[can]), kind="stable")]
    q[order[:room]] += 1
    return q


def _even(k: int, m: int) -> np.ndarray:
    """``m`` distinct positions of ``0 … k-1``, evenly spaced (both ends kept when m > 1)."""
    if m >= k:
        return np.arange(k)
    if m <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.linspace(0, k - 1, m).round().astype(np.int64)


def select(who: np.ndarray, weights: Mapping[int, float], n: int) -> np.ndarray:
    """Sorted indices of the training set: per demonstrator :func:`quotas` points evenly
    spaced over their rows of ``who`` (in its order, the logged order).

    ``who`` is the demonstrator id of each row; a demonstrator missing from ``weights``
    weighs 0.
    """
    who = np.asarray(who)
    ids = np.unique(who)
    rows = [np.flatnonzero(who == d) for d in ids]
    w = np.array([float(weights.get(int(d), 0.0)) for d in ids])
    q = quotas(np.array([len(r) for r in rows]), w, n)
    picked = [r[_even(len(r), int(m))] for r, m in zip(rows, q, strict=True)]
    return np.sort(np.concatenate(picked)) if picked else np.zeros(0, dtype=np.int64)


def training_indices(
    mode: Mode | str,
    who: np.ndarray,
    estimate: ReliabilityEstimate | None,
    n: int,
    threshold: float = 0.5,
) -> np.ndarray:
    """Sorted indices of the training set of ``mode`` (at most ``n``): the weights of
    :func:`demonstrator_weights`, drawn by :func:`select`."""
    return select(who, demonstrator_weights(mode, who, estimate, threshold), n)
