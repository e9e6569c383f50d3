"""SOGP against the exact GP it approximates, its sparsification, persistence and stability."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.stats import norm

from backend.learners.kernels import RBF
from backend.learners.registry import load_learner
from backend.learners.sogp import SOGP
from research.learners.gp import ExactGP


def _data(rng: np.random.Generator, n: int, d: int = 3) -> tuple[np.ndarray, np.ndarray]:
    X = rng.uniform(-1, 1, (n, d))
    Y = np.c_[np.sin(3 * X[:, 0]) + 0.1 * X[:, 1], X[:, 1] * X[:, 2]]
    return X, Y + 0.05 * rng.standard_normal(Y.shape)


def _mean_var(s: SOGP, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    out = [s.predict_mean_var(t) for t in T]
    return np.array([m for m, _ in out]), np.array([v for _, v in out])


def _assert_q_is_inverse_gram(s: SOGP, atol: float = 1e-6) -> None:
    """Q = K_BV⁻¹ where SOGP uses it: the residuals ``γ = k* − kᵀQk`` of inputs (here of
    the basis vectors' neighbourhood) agree with a fresh solve against K_BV. Entry by entry
    no inverse is accurate once K_BV is ill-conditioned, so entries are checked loosely."""
    n = s.size
    BV = s.BV_[:n]
    K = s.kernel_.gram(BV)
    K_inv = np.linalg.inv(K)
    assert np.abs(s.Q_[:n, :n] - K_inv).max() < 0.05 * np.abs(K_inv).max()
    probes = np.concatenate([BV, BV + 0.01, BV - 0.02])
    Kt = s.kernel_.gram(probes, BV)
    fresh = np.einsum("ij,ji->i", Kt, np.linalg.solve(K, Kt.T))
    ours = np.einsum("ij,jk,ik->i", Kt, s.Q_[:n, :n], Kt)
    np.testing.assert_allclose(ours, fresh, atol=atol)


def test_kernel_divides_exponent_by_dimension() -> None:
    k = RBF(0.2, 4)
    a, b = np.zeros(4), np.full(4, 0.3)
    expected = np.exp(-np.sum((a - b) ** 2) / (2 * 0.2**2 * 4))
    assert k.vector(a[None], b)[0] == pytest.approx(expected, rel=1e-14)
    assert k.gram(a[None], b[None])[0, 0] == pytest.approx(expected, rel=1e-14)


def test_equals_exact_gp_when_capacity_covers_data() -> None:
    rng = np.random.default_rng(1)
    X, Y = _data(rng, 120)
    cfg = SOGP.Config(w=0.4, noise=0.05, capacity=150)
    s = SOGP(3, 2, cfg)
    s.update_many(X, Y)
    assert s.size == 120
    gp = ExactGP(3, w=0.4, noise=0.05).fit(X, Y)
    T = rng.uniform(-1.2, 1.2, (60, 3))
    m_gp, v_gp = gp.predict(T)
    m, v = _mean_var(s, T)
    np.testing.assert_allclose(m, m_gp, atol=1e-6)
    np.testing.assert_allclose(v, v_gp, atol=1e-6)
    _assert_q_is_inverse_gram(s)


def test_repeated_inputs_take_the_projection_branch_and_stay_exact() -> None:
    rng = np.random.default_rng(2)
    X, Y = _data(rng, 30)
    Xr = np.concatenate([X, X[:10], X[5:15]])
    Yr = np.concatenate([Y, Y[:10] + 0.1, Y[5:15] - 0.1])
    s = SOGP(3, 2, SOGP.Config(w=0.4, noise=0.05, capacity=100))
    s.update_many(Xr, Yr)
    assert s.size == 30  # the repeats did not become basis vectors
    gp = ExactGP(3, w=0.4, noise=0.05).fit(Xr, Yr)
    T = rng.uniform(-1, 1, (40, 3))
    m_gp, v_gp = gp.predict(T)
    m, v = _mean_var(s, T)
    np.testing.assert_allclose(m, m_gp, atol=1e-6)
    np.testing.assert_allclose(v, v_gp, atol=1e-6)


def test_after_deletions_stays_close_to_full_gp() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (600, 1))
    y = np.sin(2 * np.pi * x) + 0.1 * rng.standard_normal(x.shape)
    s = SOGP(1, 1, SOGP.Config(w=0.1, noise=0.01, capacity=40))
    s.update_many(x, y)
    assert s.size == 40
    assert s.introspect()["deletions"] > 0
    gp = ExactGP(1, w=0.1, noise=0.01).fit(x, y)
    T = np.linspace(-0.95, 0.95, 200).reshape(-1, 1)
    m_gp, _ = gp.predict(T)
    m, _ = _mean_var(s, T)
    rms = float(np.sqrt(np.mean((m - m_gp) ** 2)))
    assert rms < 0.03, rms
    assert float(np.max(np.abs(m - m_gp))) < 0.1
    # Q is still the inverse Gram matrix of the surviving basis set.
    _assert_q_is_inverse_gram(s)


@pytest.mark.parametrize("w", [0.05, 0.1, 0.3, 1.0])
@pytest.mark.parametrize("order", ["sorted", "random"])
def test_dense_low_dimensional_streams_stay_well_conditioned(w: float, order: str) -> None:
    """A smooth kernel on dense 1-D inputs drives the Gram matrix of BV past what double
    precision can invert; SOGP must keep every basis vector's leave-one-out residual above
    the tolerance, stay finite and track the exact GP, also when the stream sweeps through
    the input space in order (as a robot's trajectory does)."""
    rng = np.random.default_rng(12)
    x = rng.uniform(-1, 1, (400, 1))
    if order == "sorted":
        x = np.sort(x, axis=0)
    y = np.sin(3 * x) + 0.1 * rng.standard_normal(x.shape)
    cfg = SOGP.Config(w=w, noise=0.1, capacity=300)
    s = SOGP(1, 1, cfg)
    s.update_many(x, y)
    n = s.size
    assert np.all(np.isfinite(s.C_)) and np.all(np.isfinite(s.Q_))
    assert np.diagonal(s.Q_)[:n].max() * cfg.tolerance <= 1.0
    _assert_q_is_inverse_gram(s)
    T = np.linspace(-1, 1, 200).reshape(-1, 1)
    m_gp, v_gp = ExactGP(1, w=w, noise=0.1).fit(x, y).predict(T)
    m, v = _mean_var(s, T)
    assert float(np.sqrt(np.mean((m - m_gp) ** 2))) < 0.03
    assert float(np.max(np.abs(v - v_gp))) < 0.03


def test_deletion_removes_the_lowest_scoring_basis_vector() -> None:
    rng = np.random.default_rng(4)
    X, Y = _data(rng, 26)
    s = SOGP(3, 2, SOGP.Config(w=0.4, capacity=25))
    s.update_many(X[:25], Y[:25])
    big = SOGP(3, 2, SOGP.Config(w=0.4, capacity=26))
    big.update_many(X, Y)  # identical, but keeps the 26th point
    j = int(np.argmin(big.deletion_scores()))
    s.update(X[25], Y[25])
    assert s.size == 25
    kept = {tuple(r) for r in s.BV_[: s.size]}
    expected = {tuple(r) for i, r in enumerate(big.BV_[:26]) if i != j}
    assert kept == expected
    scores = big.deletion_scores()
    a2 = np.sum(big.alpha_[:26] ** 2, axis=1)
    denom = np.diagonal(big.Q_)[:26] + np.diagonal(big.C_)[:26]
    np.testing.assert_allclose(scores, a2 / denom)


def test_memory_and_size_bounded_by_capacity() -> None:
    rng = np.random.default_rng(5)
    X, Y = _data(rng, 400)
    s = SOGP(3, 2, SOGP.Config(w=0.2, capacity=30))
    s.update_many(X[:200], Y[:200])
    mem = s.introspect()["memory_bytes"]
    s.update_many(X[200:], Y[200:])
    assert s.size <= 30
    assert s.introspect()["memory_bytes"] == mem
    assert s.introspect()["points_seen"] == 400


def test_updates_at_capacity_work_in_place_on_the_buffers() -> None:
    rng = np.random.default_rng(13)
    X, Y = rng.uniform(-1, 1, (400, 6)), rng.uniform(-1, 1, (400, 2))
    s = SOGP(6, 2, SOGP.Config(w=0.2, capacity=50))
    s.update_many(X[:200], Y[:200])
    assert s.size == 50 and s.M_.shape == (51, 51)
    buffers = [b.__array_interface__["data"][0] for b in (s.M_, s.qd_, s.alpha_, s.BV_)]
    deletions = s.deletions_
    s.update_many(X[200:], Y[200:])
    assert s.deletions_ > deletions  # appends and deletions happened
    assert [b.__array_interface__["data"][0] for b in (s.M_, s.qd_, s.alpha_, s.BV_)] == buffers
    assert s.M_.flags.f_contiguous
    assert np.shares_memory(s._diag, s.M_)  # the diagonal view still is the buffer's


def test_matches_the_pre_optimisation_sogp_to_rounding() -> None:
    """The packed, single-pass tick against the previous implementation (kept in bench/ as
    the benchmark baseline) on a stream that exercises every path: projection, append,
    append + deletion at capacity, and deletion of a redundant BV (a dense 1-D stretch)."""
    from bench.sogp_reference import ReferenceSOGP

    rng = np.random.default_rng(21)
    t = np.linspace(-1, 1, 200)
    X = np.r_[
        rng.uniform(-1, 1, (150, 2)), np.c_[t, 0.5 * np.sin(3 * t)], rng.uniform(-1, 1, (150, 2))
    ]
    Y = np.c_[np.sin(3 * X[:, 0]), X[:, 0] * X[:, 1]] + 0.05 * rng.standard_normal((500, 2))
    # On this stream: ~320 projections, 60 plain appends, ~70 appends deleting at capacity
    # and ~45 deleting a BV the newcomer made redundant.
    cfg = SOGP.Config(w=0.2, noise=0.05, capacity=60, tolerance=1e-2)
    new, ref = SOGP(2, 2, cfg), ReferenceSOGP(2, 2, cfg)
    for i in range(len(X)):
        y_new, c_new = new.predict(X[i])
        y_ref, c_ref = ref.predict(X[i])
        np.testing.assert_allclose(y_new, y_ref, rtol=1e-7, atol=1e-9)
        assert abs(c_new - c_ref) < 1e-9
        new.update(X[i], Y[i])
        ref.update(X[i], Y[i])
        assert new.size == ref.size
    assert new.deletions_ == ref.deletions_ > 100
    n = new.size
    np.testing.assert_array_equal(new.BV_[:n], ref.BV_[:n])
    for ours, theirs in ((new.C_, ref.C_), (new.Q_, ref.Q_)):
        scale = np.abs(theirs).max()
        np.testing.assert_allclose(ours[:n, :n], theirs[:n, :n], rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(new.alpha_[:n], ref.alpha_[:n], rtol=1e-7, atol=1e-9)
    # The saved state is the same format: each loads the other's.
    back = ReferenceSOGP(2, 2, cfg)
    back._set_state(*new._state())
    np.testing.assert_allclose(back.C_[:n, :n], new.C_[:n, :n], rtol=0, atol=0)


def test_padding_outside_the_used_block_stays_zero() -> None:
    rng = np.random.default_rng(6)
    X, Y = _data(rng, 300)
    s = SOGP(3, 2, SOGP.Config(w=0.2, capacity=37))
    s.update_many(X, Y)
    n = s.size
    for M in (s.C_, s.Q_):
        assert not M[n:].any() and not M[:, n:].any()
    assert not s.alpha_[n:].any() and not s.BV_[n:].any()


def test_prediction_variance_and_confidence() -> None:
    rng = np.random.default_rng(7)
    X, Y = _data(rng, 50)
    s = SOGP(3, 2, SOGP.Config(w=0.3, noise=0.1))
    mean, var = s.predict_mean_var(X[0])
    assert not mean.any() and var == pytest.approx(1.1)
    assert s.predict(X[0])[1] == 0.0
    s.update_many(X, Y)
    _, conf_near = s.predict(X[3])
    _, conf_far = s.predict(np.full(3, 50.0))
    assert conf_near > 0.5
    assert conf_far == 0.0
    y, conf = s.predict(X[3])
    m, v = s.predict_mean_var(X[3])
    np.testing.assert_array_equal(y, m)
    assert conf == pytest.approx((1.1 - v) / 1.0)


def test_log_likelihood_is_the_predictive_gaussian() -> None:
    rng = np.random.default_rng(8)
    X, Y = _data(rng, 40)
    s = SOGP(3, 2, SOGP.Config(w=0.3))
    y = np.array([0.3, -0.2])
    prior = norm.logpdf(y, 0.0, np.sqrt(1.1)).sum()
    assert s.log_likelihood(X[0], y) == pytest.approx(prior, rel=1e-12)
    s.update_many(X, Y)
    m, v = s.predict_mean_var(X[1])
    assert s.log_likelihood(X[1], y) == pytest.approx(
        norm.logpdf(y, m, np.sqrt(v)).sum(), rel=1e-12
    )


def test_copy_is_independent_and_compact() -> None:
    rng = np.random.default_rng(9)
    X, Y = _data(rng, 60)
    s = SOGP(3, 2, SOGP.Config(w=0.3, capacity=300))
    s.update_many(X[:10], Y[:10])
    s.update_many(X[10:40], Y[10:40])
    c = s.copy()
    T = rng.uniform(-1, 1, (20, 3))
    np.testing.assert_array_equal(s.predict_many(T)[0], c.predict_many(T)[0])
    assert c.introspect()["memory_bytes"] <= s.introspect()["memory_bytes"]
    before = s.predict_many(T)
    c.update_many(X[40:], Y[40:])
    after = s.predict_many(T)
    np.testing.assert_array_equal(before[0], after[0])
    assert s.size == 40 and c.size == 60
    ref = SOGP(3, 2, SOGP.Config(w=0.3, capacity=300))
    ref.update_many(X, Y)
    np.testing.assert_allclose(c.predict_many(T)[0], ref.predict_many(T)[0], atol=1e-10)


def test_load_then_continue_is_bit_identical(tmp_path) -> None:
    rng = np.random.default_rng(10)
    X, Y = _data(rng, 200)
    s = SOGP(3, 2, SOGP.Config(w=0.2, capacity=25))
    s.update_many(X[:100], Y[:100])
    s.save(tmp_path / "s.npz")
    t = load_learner(tmp_path / "s.npz")
    assert isinstance(t, SOGP)
    s.update_many(X[100:], Y[100:])
    t.update_many(X[100:], Y[100:])
    T = rng.uniform(-1, 1, (30, 3))
    np.testing.assert_array_equal(s.predict_many(T)[0], t.predict_many(T)[0])
    np.testing.assert_array_equal(s.predict_many(T)[1], t.predict_many(T)[1])


def test_config_rejects_bad_hyper_parameters() -> None:
    with pytest.raises(ValidationError):
        SOGP.Config(noise=0.0)
    with pytest.raises(ValidationError):
        SOGP.Config(capacity=0)
    with pytest.raises(ValidationError):
        SOGP.Config(w=-1.0)


@pytest.mark.slow
@pytest.mark.parametrize("capacity", [40, 12])
def test_stable_over_1e5_updates(capacity: int) -> None:
    """10^5 noisy updates on a 1-D stream: no NaN, Q still the inverse Gram matrix of BV, C
    symmetric and negative definite, variances in range, and predictions at least as good as
    a fresh fit on the most recent data. β = 40 covers sin(3πx) at w = 0.1 (the basis set
    settles); β = 12 does not, so it keeps appending and deleting on every few points."""
    rng = np.random.default_rng(11)
    n = 100_000
    x = rng.uniform(-1, 1, (n, 1))
    y = np.sin(3 * np.pi * x) + 0.3 * rng.standard_normal(x.shape)
    cfg = SOGP.Config(w=0.1, noise=0.1, capacity=capacity)
    s = SOGP(1, 1, cfg)
    s.update_many(x, y)
    m = s.size
    assert m <= capacity and s.introspect()["points_seen"] == n
    assert s.introspect()["deletions"] > 0
    C = s.C_[:m, :m]
    assert np.all(np.isfinite(C)) and np.all(np.isfinite(s.Q_)) and np.all(np.isfinite(s.alpha_))
    _assert_q_is_inverse_gram(s)
    T = np.linspace(-0.95, 0.95, 300).reshape(-1, 1)
    truth = np.sin(3 * np.pi * T)
    fresh = SOGP(1, 1, cfg)
    fresh.update_many(x[-2000:], y[-2000:])
    long_err = float(np.sqrt(np.mean((s.predict_many(T)[0] - truth) ** 2)))
    fresh_err = float(np.sqrt(np.mean((fresh.predict_many(T)[0] - truth) ** 2)))
    if capacity == 40:
        assert long_err < min(fresh_err, 0.02), (long_err, fresh_err)
    else:
        assert long_err < 1.6 * fresh_err, (long_err, fresh_err)
    _, var = _mean_var(s, T)
    assert np.all(var >= cfg.noise) and np.all(var < cfg.noise + 1.0)


def test_a_tick_at_capacity_allocates_no_beta_by_beta_matrix() -> None:
    """predict + update at capacity (appends that delete, and projections) allocate vectors
    only: the largest transient of any tick stays well under one (β+1)² matrix."""
    import tracemalloc

    rng = np.random.default_rng(8)
    beta = 120
    X, Y = rng.uniform(-1, 1, (900, 6)), rng.uniform(-1, 1, (900, 3))
    s = SOGP(6, 3, SOGP.Config(w=0.3, capacity=beta))
    s.update_many(X[:600], Y[:600])
    assert s.size == beta
    deletions = s.deletions_
    tracemalloc.start()
    try:
        worst = 0
        for x, y in zip(X[600:], Y[600:], strict=True):
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            s.predict(x)
            s.update(x, y)
            worst = max(worst, tracemalloc.get_traced_memory()[1] - base)
    finally:
        tracemalloc.stop()
    assert s.deletions_ > deletions
    assert worst < (beta + 1) ** 2 * 8 / 4, worst


def test_pickle_and_deepcopy_keep_the_shared_buffer_consistent() -> None:
    """The diagonal view into the packed C/Q buffer is rebuilt, not copied loose."""
    import copy
    import pickle

    rng = np.random.default_rng(9)
    X, Y = _data(rng, 160)
    s = SOGP(3, 2, SOGP.Config(w=0.3, capacity=40))
    s.update_many(X[:100], Y[:100])
    for twin in (copy.deepcopy(s), pickle.loads(pickle.dumps(s))):
        assert np.shares_memory(twin._diag, twin.M_)
        twin.update_many(X[100:], Y[100:])
        ref = s.copy()
        ref.update_many(X[100:], Y[100:])
        np.testing.assert_array_equal(twin.predict_many(X[:20])[0], ref.predict_many(X[:20])[0])
