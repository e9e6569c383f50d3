"""The crowd reliability estimator on synthetic demonstrators whose noise is known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from backend.crowd.reliability import estimate_reliability, resample_by_weight


def policy(X: np.ndarray) -> np.ndarray:
    """A smooth 5-D → 2-D 'policy' every demonstrator tries to show."""
    return np.stack([np.sin(2 * X[:, 0]) * np.cos(X[:, 1]), X[:, 2] ** 2 - 0.5 * X[:, 3]], 1)


def crowd(noise: list[float], wrong: list[float], ids: list[int], n: int = 600, seed: int = 0):
    """Samples of demonstrators with Gaussian ``noise`` σ and a share ``wrong`` of uniformly
    random actions; returns X, Y, who and each demonstrator's true mean squared error."""
    rng = np.random.default_rng(seed)
    X, Y, who, truth = [], [], [], []
    for s, p, d in zip(noise, wrong, ids, strict=True):
        x = rng.uniform(-1, 1, (n, 5))
        clean = policy(x)
        y = clean + s * rng.standard_normal(clean.shape)
        bad = rng.random(n) < p
        y[bad] = rng.uniform(-1, 1, (int(bad.sum()), 2))
        X.append(x)
        Y.append(y)
        who.append(np.full(n, d))
        truth.append(float(np.mean((y - clean) ** 2)))
    return np.concatenate(X), np.concatenate(Y), np.concatenate(who), np.array(truth)


def test_estimated_noise_follows_the_true_noise_and_the_unreliable_is_last():
    ids = [7, 3, 42, 11, 5]  # arbitrary, unsorted ids
    X, Y, who, truth = crowd([0.02, 0.05, 0.2, 0.05, 0.02], [0, 0, 0, 0.3, 0.6], ids)
    est = estimate_reliability(X, Y, who)
    assert est.demonstrators.tolist() == sorted(ids)
    noise = est.of(np.array(ids), "noise_var")
    rel = est.of(np.array(ids))
    assert spearmanr(noise, truth).statistic > 0.85
    # the Gaussian demonstrator of σ = 0.2 is measured near σ² = 0.04
    assert 0.02 < noise[2] < 0.08
    # the two who are wrong on 30 % / 60 % of their samples are the least reliable, in order
    assert rel[4] < rel[3] < min(rel[:3])
    assert rel[4] < 0.5
    # the better half of the crowd gets full weight
    assert rel[0] == rel[1] == 1.0
    assert est.samples.tolist() == [600] * 5


def test_an_equally_reliable_crowd_gets_equal_weights():
    X, Y, who, _ = crowd([0.1, 0.1, 0.1], [0, 0, 0], [1, 2, 3], seed=1)
    est = estimate_reliability(X, Y, who)
    assert np.all(est.reliability > 0.8)
    assert np.allclose(est.noise_var, 0.01, rtol=0.5)


def test_leaving_the_demonstrator_out_is_what_exposes_the_noise():
    # Each demonstrator alone in their own region of the input space, with different noise:
    # a model fitted with their own samples would call all of them consistent; the crowd's
    # reference (the others) still ranks them once the regions overlap in the kernel.
    rng = np.random.default_rng(2)
    X, Y, who = [], [], []
    for d, s in enumerate([0.02, 0.3, 0.05]):
        x = rng.uniform(-1, 1, (500, 5))
        x[:, 4] = 0.3 * d  # shifted, overlapping slices
        X.append(x)
        Y.append(policy(x) + s * rng.standard_normal((500, 2)))
        who.append(np.full(500, d))
    est = estimate_reliability(np.concatenate(X), np.concatenate(Y), np.concatenate(who))
    assert np.argmax(est.noise_var) == 1
    assert est.noise_var[1] > 3 * max(est.noise_var[0], est.noise_var[2])


def test_the_per_demonstrator_cap_thins_evenly():
    X, Y, who, _ = crowd([0.02, 0.2], [0, 0], [1, 2], n=900)
    est = estimate_reliability(X, Y, who, max_per_demonstrator=300)
    assert est.samples.tolist() == [300, 300]
    assert est.noise_var[1] > 2.5 * est.noise_var[0]


def test_of_refuses_an_unknown_demonstrator():
    X, Y, who, _ = crowd([0.05, 0.05], [0, 0], [1, 2], n=100)
    est = estimate_reliability(X, Y, who)
    with pytest.raises(KeyError):
        est.of(np.array([1, 9]))


@pytest.mark.parametrize(
    ("X", "Y", "who", "match"),
    [
        (np.zeros((4, 2)), np.zeros((4, 1)), np.zeros(4), "two demonstrators"),
        (np.zeros((4, 2)), np.zeros((3, 1)), np.arange(4), "need X"),
        (np.full((4, 2), np.nan), np.zeros((4, 1)), np.arange(4), "finite"),
    ],
)
def test_bad_input_is_refused(X, Y, who, match):
    with pytest.raises(ValueError, match=match):
        estimate_reliability(X, Y, who)


def test_resample_by_weight_keeps_shares_proportional_to_weight():
    w = np.concatenate([np.ones(1000), np.full(1000, 0.25)])
    idx = resample_by_weight(w, 500)
    assert np.all(np.diff(idx) > 0)  # sorted, no repeats
    assert abs(np.sum(idx < 1000) - 400) <= 1 and abs(np.sum(idx >= 1000) - 100) <= 1
    # fewer samples than asked for: the heaviest are all kept, the others in proportion
    idx = resample_by_weight(w, 5000)
    assert np.sum(idx < 1000) == 1000 and abs(np.sum(idx >= 1000) - 250) <= 1
    # kept samples are spread over the stream, not bunched at its start
    light = idx[idx >= 1000]
    assert light.min() < 1010 and light.max() > 1990
    assert resample_by_weight(np.zeros(5), 3).size == 0
    assert np.array_equal(resample_by_weight(w, 500), resample_by_weight(w, 500))


@pytest.mark.parametrize(("w", "n"), [(np.array([1.0, -1.0]), 1), (np.ones(3), 0)])
def test_resample_by_weight_refuses_bad_input(w, n):
    with pytest.raises(ValueError):
        resample_by_weight(w, n)
