"""ARD widths of the RBF kernel through SOGP, ROGER and the exact GP, and ML-II fitting."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.optimize import approx_fprime

from backend.learners.kernels import RBF
from backend.learners.registry import load_learner
from backend.learners.roger import ROGER
from backend.learners.sogp import SOGP
from research.learners.gp import ExactGP
from research.learners.hyperparams import KernelFit, _Objective, fit_kernel


def test_ard_kernel_is_the_per_dimension_formula() -> None:
    rng = np.random.default_rng(0)
    w = np.array([0.1, 0.5, 2.0])
    A, B = rng.uniform(-1, 1, (7, 3)), rng.uniform(-1, 1, (5, 3))
    expected = np.exp(-(((A[:, None] - B[None]) / w) ** 2).sum(-1) / (2 * 3))
    k = RBF(w, 3)
    assert k.ard and k.width == (0.1, 0.5, 2.0)
    np.testing.assert_allclose(k.gram(A, B), expected, rtol=1e-13)
    np.testing.assert_allclose(k.vector(A, B[0]), expected[:, 0], rtol=1e-13)
    # The input arrays are not scaled in place.
    A0 = A.copy()
    k.gram(A, B)
    k.vector(A, B[0])
    np.testing.assert_array_equal(A, A0)


def test_equal_widths_give_the_isotropic_kernel() -> None:
    rng = np.random.default_rng(1)
    A, B = rng.uniform(-1, 1, (20, 4)), rng.uniform(-1, 1, (9, 4))
    iso, ard = RBF(0.3, 4), RBF([0.3] * 4, 4)
    assert not iso.ard and isinstance(iso.width, float)
    np.testing.assert_allclose(ard.gram(A, B), iso.gram(A, B), rtol=1e-12)
    np.testing.assert_allclose(ard.vector(A, B[3]), iso.vector(A, B[3]), rtol=1e-12)
    X, Y = A, np.sin(3 * A[:, :2])
    s_iso = SOGP(4, 2, SOGP.Config(w=0.3, capacity=10))
    s_ard = SOGP(4, 2, SOGP.Config(w=(0.3, 0.3, 0.3, 0.3), capacity=10))
    s_iso.update_many(X, Y)
    s_ard.update_many(X, Y)
    np.testing.assert_allclose(s_ard.predict_many(B)[0], s_iso.predict_many(B)[0], atol=1e-9)


def test_float_width_config_is_unchanged() -> None:
    cfg = SOGP.Config(w=1)
    assert isinstance(cfg.w, float) and cfg.w == 1.0
    assert SOGP.Config().w == 0.1 and ROGER.Config().w == 0.1
    assert SOGP.Config(w=np.array([0.2, 0.4])).w == (0.2, 0.4)


@pytest.mark.parametrize("bad", [0.0, -1.0, [], [0.1, 0.0], [0.1, -2.0], [0.1, float("nan")]])
def test_bad_widths_rejected_by_configs(bad) -> None:
    with pytest.raises(ValidationError):
        SOGP.Config(w=bad)
    with pytest.raises(ValidationError):
        ROGER.Config(w=bad)


def test_width_vector_of_the_wrong_length_rejected() -> None:
    with pytest.raises(ValueError, match="one length scale per input dimension"):
        RBF([0.1, 0.2], 3)
    with pytest.raises(ValueError, match="positive and finite"):
        RBF([0.1, np.inf, 0.2], 3)
    with pytest.raises(ValueError, match="one length scale per input dimension"):
        SOGP(3, 1, SOGP.Config(w=(0.1, 0.2)))
    # ROGER builds its experts lazily; the width is still checked at construction.
    with pytest.raises(ValueError, match="one length scale per input dimension"):
        ROGER(3, 1, ROGER.Config(w=(0.1, 0.2)))
    with pytest.raises(ValueError, match="one length scale per input dimension"):
        ExactGP(2, w=[0.1, 0.2, 0.3])


def test_sogp_with_ard_equals_exact_gp_with_ard() -> None:
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (120, 3))
    Y = np.c_[np.sin(4 * X[:, 0]), X[:, 1] * X[:, 2]] + 0.05 * rng.standard_normal((120, 2))
    w = (0.15, 0.4, 0.8)
    s = SOGP(3, 2, SOGP.Config(w=w, noise=0.05, capacity=150, tolerance=1e-6))
    s.update_many(X, Y)
    assert s.size == 120
    gp = ExactGP(3, w=w, noise=0.05).fit(X, Y)
    T = rng.uniform(-1.2, 1.2, (60, 3))
    m_gp, v_gp = gp.predict(T)
    out = [s.predict_mean_var(t) for t in T]
    np.testing.assert_allclose(np.array([m for m, _ in out]), m_gp, atol=1e-6)
    np.testing.assert_allclose(np.array([v for _, v in out]), v_gp, atol=1e-6)
    # ARD is not the isotropic kernel: the widths matter.
    m_iso = ExactGP(3, w=0.4, noise=0.05).fit(X, Y).predict(T)[0]
    assert np.abs(m_iso - m_gp).max() > 0.05


def test_save_load_round_trips_vector_width(tmp_path) -> None:
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (60, 2))
    Y = np.sin(3 * X[:, :1]) + X[:, 1:] ** 2
    T = rng.uniform(-1, 1, (15, 2))
    for learner in (
        SOGP(2, 1, SOGP.Config(w=(0.2, 0.7), capacity=30)),
        ROGER(2, 1, ROGER.Config(w=(0.2, 0.7), capacity=30, particles=3), seed=1),
    ):
        learner.update_many(X, Y)
        path = tmp_path / f"{learner.kind}.npz"
        learner.save(path)
        back = load_learner(path)
        assert back.config.w == (0.2, 0.7)
        assert back.config == learner.config
        np.testing.assert_array_equal(back.predict_many(T)[0], learner.predict_many(T)[0])


def test_objective_gradient_is_the_numerical_one() -> None:
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (60, 3))
    Y = np.c_[np.sin(3 * X[:, 0]), X[:, 1]] + 0.1 * rng.standard_normal((60, 2))
    for ard, theta in ((False, [0.3, 0.4, 0.02]), (True, [0.3, 0.5, 0.2, 0.4, 0.02])):
        obj = _Objective(X, Y, ard)
        th = np.log(theta)
        num = approx_fprime(th, lambda t, o=obj: o(t)[0], 1e-6)
        np.testing.assert_allclose(obj(th)[1], num, rtol=1e-4, atol=1e-4)


def _gp_sample(rng: np.random.Generator, n: int, w: tuple[float, ...], noise: float):
    d = len(w)
    X = rng.uniform(-1, 1, (n, d))
    K = RBF(w, d).gram(X) + 1e-8 * np.eye(n)
    f = np.linalg.cholesky(K) @ rng.standard_normal((n, 2))
    return X, f + np.sqrt(noise) * rng.standard_normal((n, 2))


def test_fit_kernel_recovers_known_ard_widths() -> None:
    rng = np.random.default_rng(5)
    true_w, true_noise = (0.15, 0.6), 0.01
    X, Y = _gp_sample(rng, 300, true_w, true_noise)
    fit = fit_kernel(X, Y, ard=True)
    assert isinstance(fit, KernelFit) and fit.n_points == 300
    assert isinstance(fit.w, tuple) and len(fit.w) == 2
    np.testing.assert_allclose(fit.w, true_w, rtol=0.25)
    assert fit.signal_variance == pytest.approx(1.0, rel=0.5)
    assert fit.noise == pytest.approx(true_noise, rel=0.5)
    assert fit.noise == pytest.approx(fit.noise_variance / fit.signal_variance)
    assert fit.log_marginal_likelihood > fit.initial_log_marginal_likelihood + 10
    # ARD explains this data better than the best single width.
    iso = fit_kernel(X, Y, ard=False)
    assert isinstance(iso.w, float)
    assert fit.log_marginal_likelihood > iso.log_marginal_likelihood + 5
    assert min(true_w) < iso.w < max(true_w)
    # The fit is usable as learner settings.
    gp = ExactGP(2, **fit.config_kwargs()).fit(X, Y)
    assert np.all(np.isfinite(gp.predict(X[:5])[0]))
    SOGP(2, 2, SOGP.Config(**fit.config_kwargs()))


def test_fit_kernel_subsamples_deterministically() -> None:
    rng = np.random.default_rng(6)
    X, Y = _gp_sample(rng, 200, (0.3,), 0.01)
    a = fit_kernel(X, Y[:, 0], max_points=80, seed=1)
    b = fit_kernel(X, Y[:, 0], max_points=80, seed=1)
    assert a.n_points == 80 and isinstance(a.w, float)  # 1-D: isotropic even with ard=True
    assert a == b


def test_fit_kernel_rejects_bad_batches() -> None:
    X = np.zeros((10, 2))
    with pytest.raises(ValueError, match="matching rows"):
        fit_kernel(X, np.ones(9))
    with pytest.raises(ValueError, match="at least 3"):
        fit_kernel(X[:2], np.ones(2))
    with pytest.raises(ValueError, match="finite"):
        fit_kernel(np.full((10, 2), np.nan), np.ones(10))
    with pytest.raises(ValueError, match="all zero"):
        fit_kernel(np.random.default_rng(0).uniform(size=(10, 2)), np.zeros(10))


def test_the_online_learners_leave_scipy_spatial_unimported() -> None:
    """scipy.spatial (with scipy.sparse, ≈ 6 MB of RSS) is loaded only for a Gram matrix, so a
    process holding SOGP or ROGER learners does not carry it."""
    code = (
        "import sys; import backend.learners.roger, backend.learners.sogp; "
        "print('scipy.spatial' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
