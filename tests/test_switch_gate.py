"""The softmax switch gate (backend/learners/switch_gate.py) and the temporal ROGER that
scores its experts with it (``switch_gate="softmax"``, issue 20): it puts the boundary
between two experts where their points meet, learns online and in batch, and saves and
loads with the learner."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.learners.niw import NIWGate, NIWPrior
from backend.learners.registry import load_learner
from backend.learners.roger_temporal import ROGERTemporal, ROGERTemporalConfig
from backend.learners.switch_gate import SwitchGate


def _approach_and_trap(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """1-D caricature of the multimap scorer's seek -> trap hand-over: the approach's
    points crowd the near side of the boundary at 0.9, the trap's are spread beyond it
    around 1.6. Lineages 7 (approach) and 11 (trap)."""
    rng = np.random.default_rng(seed)
    approach = 0.9 - np.abs(rng.normal(0, 0.1, 600))
    trap = rng.uniform(0.9, 2.3, 300)
    X = np.concatenate([approach, trap])[:, None]
    labels = np.array([7] * 600 + [11] * 300)
    return X, labels


def test_fit_puts_the_boundary_where_the_points_meet_not_where_a_density_thins() -> None:
    X, labels = _approach_and_trap()
    gate = SwitchGate(1, l2=1e-4)
    assert gate.fit(X, labels) > 0.95
    just_past = np.array([0.94])  # the trap's side, near the approach's dense end
    # the scaled likelihood the temporal ROGER scores with: log p(k | x) - log p(k)
    scaled = gate.log_posterior(just_past, [7, 11]) - np.log([600 / 900, 300 / 900])
    assert scaled[1] > scaled[0] + 0.3
    # The generative gates answer the other way there: that is the failure it mends.
    dens = []
    for k in (7, 11):
        g = NIWGate(NIWPrior(1, kappa0=0.1, nu0=3.0, lambda0=0.01))
        for x in X[labels == k]:
            g.add(x)
        dens.append(float(g.logpdf(just_past)))
    assert dens[0] > dens[1] + 0.5
    # well inside each side, it is sure
    assert gate.log_posterior(np.array([0.3]), [7, 11])[0] > np.log(0.99)
    assert gate.log_posterior(np.array([2.0]), [7, 11])[1] > np.log(0.99)


def test_online_steps_learn_the_same_boundary() -> None:
    X, labels = _approach_and_trap()
    order = np.random.default_rng(1).permutation(len(X))
    gate = SwitchGate(1, lr=0.5)
    for _ in range(3):
        for i in order:
            gate.update(X[i], int(labels[i]), [7, 11])
    Xt, lt = _approach_and_trap(seed=2)
    guess = np.array([[7, 11][int(np.argmax(gate.log_posterior(x, [7, 11])))] for x in Xt])
    assert (guess == lt).mean() > 0.9
    assert gate.n == 3 * len(X)


def test_posterior_is_over_the_named_experts_and_an_unknown_one_gets_no_weight_row() -> None:
    X, labels = _approach_and_trap()
    gate = SwitchGate(1)
    gate.fit(X, labels)
    post = gate.log_posterior(np.array([0.3]), [7, 11, 99])
    assert post.shape == (3,) and np.isclose(np.exp(post).sum(), 1.0)
    assert 99 not in gate.rows  # asking does not grow the table
    gate.prune({11})
    assert set(gate.rows) == {11} and gate.W.shape == (1, 2)


def test_state_round_trip_and_malformed_state_is_refused() -> None:
    X, labels = _approach_and_trap()
    gate = SwitchGate(1)
    gate.fit(X, labels)
    back = SwitchGate(1)
    back.load(gate.arrays())
    for v in (0.2, 0.9, 1.4):
        np.testing.assert_array_equal(
            gate.log_posterior(np.array([v]), [7, 11]), back.log_posterior(np.array([v]), [7, 11])
        )
    bad = gate.arrays()
    bad["switch_W"] = bad["switch_W"][:, :1]
    fresh = SwitchGate(1)
    with pytest.raises(ValueError, match="shape"):
        fresh.load(bad)
    assert fresh.rows == {} and fresh.W.shape == (0, 2)  # unchanged
    nan = gate.arrays()
    nan["switch_W"][0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        fresh.load(nan)


def _runs(n: int = 600, run: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 1))
    which = (np.arange(n) // run) % 2
    y = np.where(which[:, None] == 0, 0.6, -0.6) + 0.3 * x + 0.03 * rng.normal(size=(n, 1))
    return x, y


def _softmax_learner() -> ROGERTemporal:
    x, y = _runs()
    m = ROGERTemporal(1, 1, ROGERTemporalConfig(w=0.5, noise=0.01, switch_gate="softmax"), seed=0)
    m.update_many(x, y)
    return m


def test_the_temporal_learner_trains_its_softmax_online_and_refits_it() -> None:
    m = _softmax_learner()
    best = m.particles_[m.best_particle()]
    lineages = {e.lineage for e in best.experts}
    assert lineages and lineages <= set(m.switch_.rows)
    assert m.switch_.n == 600
    assert 0.5 < m.refit_switch_gate() <= 1.0  # the window's labels, as the particle has them
    out = [m.predict([v])[0][0] for v in np.linspace(-1, 1, 20)]
    assert np.all(np.isfinite(out)) and np.all(np.sign(out) == np.sign(out[0]))


def test_density_is_the_default_and_fits_nothing() -> None:
    x, y = _runs()
    m = ROGERTemporal(1, 1, ROGERTemporalConfig(w=0.5, noise=0.01), seed=0)
    m.update_many(x, y)
    assert m.config.switch_gate == "density"
    assert m.switch_.rows == {} and m.refit_switch_gate() == 0.0


def test_save_load_keeps_the_softmax(tmp_path: Path) -> None:
    m = _softmax_learner()
    m.refit_switch_gate()
    m.save(tmp_path / "s.npz")
    back = load_learner(tmp_path / "s.npz")
    assert isinstance(back, ROGERTemporal) and back.config.switch_gate == "softmax"
    np.testing.assert_array_equal(back.switch_.W, m.switch_.W)
    probe = np.linspace(-1, 1, 15)
    np.testing.assert_array_equal(
        [m.predict([v])[0] for v in probe], [back.predict([v])[0] for v in probe]
    )


@pytest.mark.parametrize(
    "params",
    [
        {"switch_lr": 10.0, "switch_l2": 1e-6, "switch_power": 100.0},
        {"switch_lr": 1e-6, "switch_l2": 1e3, "switch_power": 1e-3},
    ],
)
def test_the_softmax_stays_finite_at_its_bounds(params: dict[str, float]) -> None:
    """The settings come from whoever creates a session: at the ends of their ranges the
    learner's predictions and confidences stay finite (as tests/test_learner_bounds.py
    checks for the default gate)."""
    x, y = _runs(n=300)
    m = ROGERTemporal(
        1, 1, ROGERTemporalConfig(w=0.5, noise=0.01, switch_gate="softmax", **params), seed=0
    )
    m.update_many(x, y)
    m.refit_switch_gate()
    for v in np.linspace(-1, 1, 9):
        mean, conf = m.predict([v])
        assert np.all(np.isfinite(mean)) and 0.0 <= conf <= 1.0
    assert np.all(np.isfinite(m.switch_.W))


def test_a_file_from_before_the_switch_gate_gets_it_fitted_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    m = _softmax_learner()
    m.refit_switch_gate()
    m.save(tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz") as f:
        old = {k: f[k] for k in f.files if not k.startswith(("switch_", "longest_", "current_"))}
    np.savez(tmp_path / "old.npz", **old)  # before the switch gate and the run lengths
    fits: list[int] = []
    real_fit = SwitchGate.fit
    monkeypatch.setattr(
        SwitchGate, "fit", lambda self, *a, **k: fits.append(1) or real_fit(self, *a, **k)
    )
    back = load_learner(tmp_path / "old.npz")
    assert isinstance(back, ROGERTemporal) and len(fits) == 1
    assert back.longest_runs() == m.longest_runs()  # recounted from the window
    # the same fit as the saved one, up to L-BFGS's stopping tolerance (cold against warm start)
    np.testing.assert_allclose(back.switch_.W, m.switch_.W, rtol=1e-3)
