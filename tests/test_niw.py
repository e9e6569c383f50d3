"""NIW gate: posterior statistics against eq. 4.8, Student-t against scipy, rank-one updates."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_t

from backend.learners.niw import (
    NIWGate,
    NIWPrior,
    add_point,
    cholupdate,
    student_t_logpdf,
)


def batch_posterior(prior: NIWPrior, X: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """κ_n, ν_n, μ_n, Λ_n from the batch formulas (SPEC §5 / eq. 4.8)."""
    n = len(X)
    xbar = X.mean(axis=0)
    S = (X - xbar).T @ (X - xbar)
    kappa = prior.kappa0 + n
    nu = prior.nu0 + n
    mu = (prior.kappa0 * prior.mu0 + n * xbar) / kappa
    d = xbar - prior.mu0
    lam = prior.lambda0 + S + (prior.kappa0 * n / kappa) * np.outer(d, d)
    return kappa, nu, mu, lam


def scipy_predictive(prior: NIWPrior, X: np.ndarray) -> multivariate_t:
    D = prior.dim
    if len(X):
        kappa, nu, mu, lam = batch_posterior(prior, X)
    else:
        kappa, nu, mu, lam = prior.kappa0, prior.nu0, prior.mu0, prior.lambda0
    dof = nu - D + 1
    return multivariate_t(loc=mu, shape=lam * (kappa + 1) / (kappa * dof), df=dof)


def random_prior(rng: np.random.Generator, D: int) -> NIWPrior:
    A = rng.normal(size=(D, D))
    lam0 = A @ A.T / D + 0.5 * np.eye(D)
    return NIWPrior(D, kappa0=0.3, nu0=D + 0.5, lambda0=lam0, mu0=rng.normal(size=D))


@pytest.mark.parametrize("D", [1, 3, 24])
def test_posterior_statistics_match_batch_formulas(D: int) -> None:
    rng = np.random.default_rng(D)
    prior = random_prior(rng, D)
    X = rng.normal(size=(40, D)) * 0.5 + 1.0
    gate = NIWGate(prior)
    for x in X:
        gate.add(x)
    kappa, nu, mu, lam = batch_posterior(prior, X)
    assert gate.n == 40
    assert gate.kappa == pytest.approx(kappa)
    assert gate.nu == pytest.approx(nu)
    np.testing.assert_allclose(gate.mu, mu, atol=1e-12)
    np.testing.assert_allclose(gate.scale_matrix, lam, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(gate.logdet, np.linalg.slogdet(lam)[1], rtol=1e-10)


@pytest.mark.parametrize("D", [1, 2, 5, 13])
@pytest.mark.parametrize("n", [0, 1, 7, 60])
def test_student_t_matches_scipy(D: int, n: int) -> None:
    rng = np.random.default_rng(10 * D + n)
    prior = random_prior(rng, D)
    X = rng.normal(size=(n, D))
    gate = NIWGate(prior)
    for x in X:
        gate.add(x)
    queries = rng.normal(size=(6, D)) * 2.0
    np.testing.assert_allclose(
        gate.logpdf(queries), scipy_predictive(prior, X).logpdf(queries), rtol=1e-9
    )
    assert gate.logpdf(queries[0]) == pytest.approx(scipy_predictive(prior, X).logpdf(queries[0]))


def test_batched_logpdf_over_gates_matches_each_gate() -> None:
    rng = np.random.default_rng(3)
    D = 24
    prior = NIWPrior(D, kappa0=0.1, nu0=D + 1.0, lambda0=1.0)
    sets = [rng.normal(size=(m, D)) * 0.2 + rng.uniform(-1, 1, D) for m in (0, 1, 5, 30, 80)]
    gates = []
    for X in sets:
        g = NIWGate(prior)
        for x in X:
            g.add(x)
        gates.append(g)
    x = rng.uniform(-1, 1, D)
    got = student_t_logpdf(x, gates)
    want = [scipy_predictive(prior, X).logpdf(x) for X in sets]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # one input per gate, and several inputs against every gate
    per_gate = rng.uniform(-1, 1, (len(gates), D))
    np.testing.assert_allclose(
        student_t_logpdf(per_gate, gates),
        [scipy_predictive(prior, X).logpdf(q) for X, q in zip(sets, per_gate, strict=True)],
        rtol=1e-9,
    )
    many = rng.uniform(-1, 1, (4, 1, D))
    assert student_t_logpdf(many, gates).shape == (4, len(gates))
    np.testing.assert_allclose(
        student_t_logpdf(many, gates)[2], student_t_logpdf(many[2, 0], gates)
    )


def test_remove_undoes_add() -> None:
    rng = np.random.default_rng(4)
    D = 6
    prior = random_prior(rng, D)
    X = rng.normal(size=(25, D))
    full = NIWGate(prior)
    for x in X:
        full.add(x)
    for i in (3, 17, 0):
        full.remove(X[i])
    rest = np.delete(X, [3, 17, 0], axis=0)
    _, _, mu, lam = batch_posterior(prior, rest)
    assert full.n == 22
    np.testing.assert_allclose(full.mu, mu, atol=1e-12)
    np.testing.assert_allclose(full.scale_matrix, lam, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(full.chol, np.linalg.cholesky(lam), atol=1e-9)
    # removing everything returns to the prior exactly
    for x in rest:
        full.remove(x)
    assert full.n == 0
    np.testing.assert_allclose(full.mu, prior.mu0, atol=1e-10)
    np.testing.assert_allclose(full.scale_matrix, prior.lambda0, atol=1e-9)


def test_remove_rejects_impossible_downdates_and_changes_nothing() -> None:
    prior = NIWPrior(2, kappa0=0.1, nu0=2.0, lambda0=0.01)
    gate = NIWGate(prior)
    with pytest.raises(ValueError, match="empty"):
        gate.remove(np.zeros(2))
    gate.add(np.array([0.1, 0.1]))
    gate.add(np.array([0.12, 0.1]))
    before = (gate.n, gate.mu.copy(), gate.chol.copy(), gate.logdet)
    with pytest.raises(ValueError, match="positive definite"):
        gate.remove(np.array([50.0, -50.0]))  # never absorbed: Λ would lose definiteness
    assert gate.n == before[0]
    np.testing.assert_array_equal(gate.mu, before[1])
    np.testing.assert_array_equal(gate.chol, before[2])
    assert gate.logdet == before[3]


def test_cholupdate_batch_update_and_downdate() -> None:
    rng = np.random.default_rng(5)
    G, D = 4, 7
    A = rng.normal(size=(G, D, D))
    M = A @ A.transpose(0, 2, 1) + D * np.eye(D)
    L = np.linalg.cholesky(M)
    V = rng.normal(size=(G, D))
    up = L.copy()
    cholupdate(up, V)
    np.testing.assert_allclose(up, np.linalg.cholesky(M + V[:, :, None] * V[:, None, :]))
    down = up.copy()
    cholupdate(down, V, downdate=True)
    np.testing.assert_allclose(down, L, atol=1e-10)
    single = L[0].copy()
    cholupdate(single, V[0])
    np.testing.assert_allclose(single, up[0])


def test_add_point_batches_like_single_adds() -> None:
    rng = np.random.default_rng(6)
    D = 5
    prior = NIWPrior(D, kappa0=0.1, nu0=D + 1.0, lambda0=1.0)
    gates = [NIWGate(prior) for _ in range(3)]
    twins = [NIWGate(prior) for _ in range(3)]
    for g, t, m in zip(gates, twins, (0, 2, 9), strict=True):
        for x in rng.normal(size=(m, D)):
            g.add(x)
            t.add(x)
    x = rng.normal(size=D)
    add_point(gates, x)
    for t in twins:
        t.add(x)
    for g, t in zip(gates, twins, strict=True):
        assert g.n == t.n
        np.testing.assert_allclose(g.mu, t.mu)
        np.testing.assert_allclose(g.chol, t.chol)
        assert g.logdet == pytest.approx(t.logdet)
    with pytest.raises(ValueError, match="distinct"):
        add_point([gates[0], gates[0]], x)


def test_copy_is_independent() -> None:
    prior = NIWPrior(2, kappa0=0.1, nu0=2.0, lambda0=1.0)
    g = NIWGate(prior)
    g.add(np.array([0.3, 0.4]))
    c = g.copy()
    c.add(np.array([-0.5, 0.1]))
    assert g.n == 1 and c.n == 2
    assert not np.allclose(g.chol, c.chol)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"nu0": 2.0},  # D − 1 = 2 is not enough
        {"kappa0": 0.0},
        {"lambda0": -1.0},
        {"lambda0": np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])},
        {"mu0": np.zeros(2)},
    ],
)
def test_prior_rejects_bad_hyper_parameters(kwargs: dict) -> None:
    args = {"kappa0": 0.1, "nu0": 4.0, "lambda0": 1.0} | kwargs
    with pytest.raises(ValueError):
        NIWPrior(3, **args)
