"""Fearnhead–Clifford resampling against its definition (SPEC §5)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from backend.learners.resampling import optimal_threshold, resample


class FixedUniform:
    """Stands in for a Generator whose single uniform draw is ``fraction`` of the range."""

    def __init__(self, fraction: float) -> None:
        self.fraction = fraction

    def uniform(self, low: float, high: float) -> float:
        return low + self.fraction * (high - low)


def solve_c(w: np.ndarray, n: int) -> float:
    """The c of Σ min(c·w_i, 1) = n, by root finding (independent of the implementation)."""
    return brentq(lambda c: np.minimum(c * w, 1.0).sum() - n, 1e-12, 1e12, xtol=1e-14)


def reference_walk(w: np.ndarray, rest: list[int], K: float, u: float) -> list[int]:
    """The stratified pass exactly as SPEC §5 words it."""
    chosen = []
    for i in rest:
        u -= w[i]
        if u <= 0:
            chosen.append(i)
            u += K
    return chosen


def random_weights(rng: np.random.Generator, m: int) -> np.ndarray:
    w = rng.gamma(0.3, size=m)  # skewed: a few large, many small
    return w / w.sum()


@pytest.mark.parametrize("seed", range(8))
def test_kept_and_resampled_weights_follow_the_definition(seed: int) -> None:
    rng = np.random.default_rng(seed)
    w = random_weights(rng, 60)
    n = 10
    c = solve_c(w, n)
    idx, new_w = resample(np.log(w), n, rng)
    assert len(idx) == n
    assert len(set(idx.tolist())) == n  # no duplicates
    assert new_w.sum() == pytest.approx(1.0)
    above = set(np.flatnonzero(c * w >= 1.0).tolist())
    assert above <= set(idx.tolist())  # every candidate above the threshold survives
    for i, nw in zip(idx, new_w, strict=True):
        if i in above:
            assert nw == pytest.approx(w[i], rel=1e-9)  # kept with its own weight
        else:
            assert nw == pytest.approx(1.0 / c, rel=1e-6)  # resampled with weight K = 1/c
    kept, width = optimal_threshold(w, n)
    assert kept == len(above)
    assert width == pytest.approx(1.0 / c, rel=1e-6)


@pytest.mark.parametrize("fraction", [0.0, 0.13, 0.5, 0.999])
def test_stratified_pass_matches_the_spec_walk(fraction: float) -> None:
    rng = np.random.default_rng(42)
    w = random_weights(rng, 40)
    n = 7
    L, K = optimal_threshold(w, n)
    order = np.argsort(-w, kind="stable")
    rest = sorted(order[L:].tolist())
    expected = set(order[:L].tolist()) | set(reference_walk(w, rest, K, fraction * K)[: n - L])
    idx, _ = resample(np.log(w), n, FixedUniform(fraction))  # type: ignore[arg-type]
    assert set(idx.tolist()) == expected
    assert len(idx) == n


def test_resampling_is_unbiased() -> None:
    """E[new weight of i] = w_i: survivors below the threshold are picked with probability c·w_i."""
    rng = np.random.default_rng(7)
    w = random_weights(rng, 25)
    n = 6
    total = np.zeros_like(w)
    hits = np.zeros_like(w)
    trials = 4000
    for _ in range(trials):
        idx, new_w = resample(np.log(w), n, rng)
        total[idx] += new_w
        hits[idx] += 1
    c = solve_c(w, n)
    np.testing.assert_allclose(total / trials, w, atol=0.01)
    np.testing.assert_allclose(hits / trials, np.minimum(c * w, 1.0), atol=0.03)


def test_few_candidates_are_all_kept() -> None:
    w = np.array([0.2, 0.5, 0.3])
    idx, new_w = resample(np.log(w), 5, np.random.default_rng(0))
    assert idx.tolist() == [0, 1, 2]
    np.testing.assert_allclose(new_w, w)


def test_zero_weight_candidates_never_survive() -> None:
    lw = np.array([0.0, -np.inf, np.log(0.5), -np.inf, np.log(0.25), np.log(0.01)])
    for seed in range(20):
        idx, new_w = resample(lw, 3, np.random.default_rng(seed))
        assert not set(idx.tolist()) & {1, 3}
        assert new_w.sum() == pytest.approx(1.0)
    idx, new_w = resample(lw, 10, np.random.default_rng(0))
    assert idx.tolist() == [0, 2, 4, 5]  # fewer than n positive: all of them


def test_large_candidates_are_kept_outright() -> None:
    w = np.array([0.6, 0.2, 0.1, 0.05, 0.05])
    kept, width = optimal_threshold(w, 3)
    assert kept == 2 and width == pytest.approx(0.2)  # c = 5: c·0.6 ≥ 1, c·0.2 = 1, c·0.1 < 1
    for seed in range(10):
        idx, new_w = resample(np.log(w), 3, np.random.default_rng(seed))
        assert idx[:2].tolist() == [0, 1] and len(idx) == 3
        np.testing.assert_allclose(new_w, [0.6, 0.2, 0.2])
    assert optimal_threshold(np.array([0.5, 0.3, 0.2, 0.0]), 3) == (3, np.inf)


def test_log_weights_need_not_be_normalised() -> None:
    rng = np.random.default_rng(1)
    w = random_weights(rng, 30)
    a = resample(np.log(w) - 700.0, 5, np.random.default_rng(3))
    b = resample(np.log(w), 5, np.random.default_rng(3))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(a[1], b[1])


@pytest.mark.parametrize(
    ("lw", "n"),
    [
        (np.array([]), 3),
        (np.array([0.0, np.nan]), 1),
        (np.array([-np.inf, -np.inf]), 1),
        (np.array([0.0, np.inf]), 1),
        (np.array([0.0, 1.0]), 0),
    ],
)
def test_bad_input_is_rejected(lw: np.ndarray, n: int) -> None:
    with pytest.raises(ValueError):
        resample(lw, n, np.random.default_rng(0))
