"""Fearnhead–Clifford optimal resampling (JRSS-B 65, 2003, §3.1): M weighted candidates to N.

The candidates whose weight is large enough (``c·w_i ≥ 1`` for the ``c`` solving
``Σ_i min(c·w_i, 1) = N``) are kept with their own weights; the others are thinned by
stratified resampling to ``N − L`` survivors of weight ``K = 1/c`` each. Every small candidate
has ``w_i < K``, so one stratum can select it at most once: the result never holds a
duplicate, and the expected new weight of every candidate equals its old weight (unbiased).
"""

from __future__ import annotations

import numpy as np


def optimal_threshold(weights: np.ndarray, n: int) -> tuple[int, float]:
    """Number ``L`` of candidates kept outright and the stratum width ``K = 1/c``.

    Parameters
    ----------
    weights : ndarray, shape (M,)
        Normalised non-negative weights, ``M > n``.
    n : int
        Target number of particles.

    Returns
    -------
    L : int
        The ``L`` largest weights satisfy ``c·w ≥ 1`` and are kept.
    K : float
        ``Σ_rest w / (n − L)``; ``inf`` when ``L == n`` (nothing is resampled).
    """
    w = np.sort(weights)[::-1]
    tail = np.cumsum(w[::-1])[::-1]  # tail[j] = Σ_{i ≥ j} w_(i)
    for L in range(n):
        rest = tail[L]
        if rest <= 0.0:
            return L, np.inf
        # c = (n − L)/rest; the largest remaining weight decides whether it is kept too.
        if w[L] * (n - L) < rest:
            return L, rest / (n - L)
    return n, np.inf


def resample(
    log_weights: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Select at most ``n`` distinct candidates and give them new normalised weights.

    Parameters
    ----------
    log_weights : ndarray, shape (M,)
        Unnormalised log weights of the candidates (``-inf`` allowed for impossible ones).
    n : int
        Number of particles to keep (``≥ 1``).
    rng : numpy.random.Generator
        Source of the single uniform draw of the stratified pass.

    Returns
    -------
    indices : ndarray of int, shape (≤ n,)
        Selected candidates, distinct, in increasing order.
    weights : ndarray, shape (≤ n,)
        Their new weights, summing to 1.

    Notes
    -----
    When ``M ≤ n`` every candidate of positive weight is kept with its own weight. Otherwise
    the ``L`` candidates above the threshold keep their weights; the rest are walked in index
    order with ``U ~ U[0, K]``: ``U −= w_i`` and, when ``U ≤ 0``, ``i`` is selected with weight
    ``K`` and ``U += K`` — exactly ``n − L`` are selected. Fewer than ``n`` come back only when
    fewer than ``n`` candidates have positive weight.

    Examples
    --------
    >>> idx, w = resample(np.log([0.5, 0.3, 0.1, 0.1]), 3, np.random.default_rng(0))
    >>> idx[:2].tolist(), float(w.sum())
    ([0, 1], 1.0)
    """
    lw = np.asarray(log_weights, dtype=float).reshape(-1)
    if n < 1:
        raise ValueError("n must be at least 1")
    if lw.size == 0 or np.any(np.isnan(lw)) or np.any(lw == np.inf):
        raise ValueError("log weights must be a non-empty array of finite values or -inf")
    top = lw.max()
    if top == -np.inf:
        raise ValueError("all candidates have zero weight")
    w = np.exp(lw - top)
    w /= w.sum()
    alive = np.flatnonzero(w > 0.0)
    if alive.size <= n:
        return alive, w[alive] / w[alive].sum()
    L, K = optimal_threshold(w, n)
    order = np.argsort(-w, kind="stable")
    keep = order[:L]
    new_w = np.zeros_like(w)
    new_w[keep] = w[keep]
    if n > L and np.isfinite(K):
        rest = np.sort(order[L:])
        rest = rest[w[rest] > 0.0]
        u = rng.uniform(0.0, K)
        # The walk "U −= w_i; select when U ≤ 0, then U += K" selects i exactly when a point
        # U + jK (j = 0, 1, ...) falls in (cum_{i−1}, cum_i]; counting those points per prefix
        # does the walk without a Python loop (each w_i < K, so at most one point per i).
        cum = np.cumsum(w[rest])
        crossed = np.where(cum >= u, np.floor((cum - u) / K) + 1.0, 0.0)
        chosen = rest[np.diff(crossed, prepend=0.0) > 0.0].tolist()
        # Rounding can leave the last stratum a hair short; the final candidates finish it.
        missing = (n - L) - len(chosen)
        if missing > 0:
            taken = set(chosen)
            spare = [int(i) for i in rest[::-1] if int(i) not in taken]
            chosen.extend(spare[:missing])
        new_w[np.asarray(chosen[: n - L], dtype=int)] = K
    idx = np.flatnonzero(new_w > 0.0)
    return idx, new_w[idx] / new_w[idx].sum()
