"""ROGER's branch-separating settings (issue 20, item 4): the output gate, the experts' own
noise, the mode blend (backend/learners/output_gate.py), the most probable expert and the
pooled GP, and what they do on a multimap that the thesis' ROGER splits by input instead of
by branch and on a heteroscedastic unimap it cuts into pieces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from backend.learners.base import LearnerFormatError
from backend.learners.niw import NIWPrior
from backend.learners.output_gate import (
    ExpertNoise,
    OutputGate,
    calibrated_loglik,
    mode_blend,
)
from backend.learners.registry import learner_class, load_learner
from backend.learners.roger import ROGER, ROGERConfig
from bench import functions as fb
from bench import multimaps as mm

SEPARATING = fb.SEPARATING


def test_output_gate_conditional_is_a_density_in_y() -> None:
    """log St(y | x) = joint − input marginal: it integrates to 1 over y at any x."""
    rng = np.random.default_rng(0)
    og = OutputGate(NIWPrior(2, 0.1, 3.0, 1.0), 1, 0.01)
    joint, xgate = og.new(), og.empty_x.__class__(og.x_prior)
    for _ in range(7):
        x = rng.uniform(-1, 1, 2)
        joint.add(OutputGate.pair(x, np.array([0.5 * x[0] + 0.1 * rng.normal()])))
        xgate.add(x)
    ys = np.linspace(-30, 30, 60001)
    for x in (np.zeros(2), np.array([0.9, -0.7])):
        x_lp = np.array([xgate.logpdf(x)])
        lp = np.array([og.cond_logpdf(x, np.array([y]), [joint], x_lp)[0] for y in ys[::50]])
        mass = np.trapezoid(np.exp(lp), ys[::50])
        assert mass == pytest.approx(1.0, abs=2e-3)


def test_calibrated_likelihood_is_a_density_and_widens_with_the_residuals() -> None:
    ys = np.linspace(-20, 20, 40001)
    for zs, zn in ((0.0, 0.0), (40.0, 10.0), (1.0, 10.0)):
        lp = np.array([calibrated_loglik(np.array([y]), np.zeros(1), 0.1, zs, zn, 2.0) for y in ys])
        assert np.trapezoid(np.exp(lp), ys) == pytest.approx(1.0, abs=1e-3)
    far = np.array([1.0])
    # An expert whose residuals ran 4x its configured noise finds a 3-sigma point likely.
    assert calibrated_loglik(far, np.zeros(1), 0.1, 40.0, 10.0, 2.0) > calibrated_loglik(
        far, np.zeros(1), 0.1, 10.0, 10.0, 2.0
    )


class _Kernel:
    def vector(self, X: np.ndarray, x: np.ndarray) -> np.ndarray:
        return np.exp(-np.sum((X - x) ** 2, axis=1) / 0.02)


def test_noise_anchors_give_a_local_scale() -> None:
    rec = ExpertNoise(1, 8)
    for i in range(8):
        x = np.array([-1.0 + 2.0 * (i % 2)])  # quiet at -1, noisy at +1
        rec.add(x, 9.0 if x[0] > 0 else 0.25, 1)
    zs_q, zn_q = rec.at(np.array([-1.0]), _Kernel())
    zs_n, zn_n = rec.at(np.array([1.0]), _Kernel())
    assert zs_q / zn_q == pytest.approx(0.25) and zs_n / zn_n == pytest.approx(9.0)
    assert rec.zs / rec.zn == pytest.approx((9.0 + 0.25) / 2)


def test_mode_blend_never_averages_branches() -> None:
    means = np.array([[0.8], [0.82], [-0.8], [0.0]])
    var = np.array([0.01, 0.02, 0.01, 1.01])  # the last: an expert with no data here
    prob = np.array([0.3, 0.2, 0.4, 0.1])
    m, v, a = mode_blend(means, var, prob, 0, 2.0)
    assert 0.8 <= m[0] <= 0.82 and v == pytest.approx(0.01) and a == 0  # the two that agree
    m, _, a = mode_blend(means, var, prob, 2, 2.0)
    assert m[0] == pytest.approx(-0.8, abs=0.01) and a == 2  # the other branch
    m, v, a = mode_blend(means, var, prob, 3, 2.0)
    assert abs(abs(m[0]) - 0.8) < 0.03 and v == pytest.approx(0.01) and a in (0, 2)  # defers


def _own_and_ratio(roger: dict) -> tuple[list[int], float]:
    name = "mm3b2d_shuffled"
    s = fb.SETTINGS[name]
    (split,) = mm.GENERATED[name]()
    res = fb.run_dataset(name, [split], fb.replace(s, roger=roger), roger_seeds=1)
    return res.own, res.mse["roger"] / res.mse["sogp"]


def test_three_branches_over_a_2d_input_each_get_an_expert() -> None:
    """The issue's case: the thesis' ROGER splits the input space (no branch has an expert
    of its own, the error is SOGP's size); the separating settings give each branch one."""
    own, ratio = _own_and_ratio(SEPARATING)
    assert own == [3] and ratio <= fb.MULTIMAP_RATIO
    own, ratio = _own_and_ratio({})
    assert own[0] < 3 and ratio > 0.5


def _unimap_ratio(roger: dict, hand_tuned: bool, refine: bool = True) -> float:
    name = "hetero1d"
    (split,) = mm.GENERATED[name]()
    s = fb.replace(fb.SETTINGS[name], roger=roger)
    if not refine:
        s = fb.replace(s, refine_stays=())
    res = fb.run_dataset(name, [split], s, 1, hand_tuned=hand_tuned)
    return res.mse["roger"] / res.mse["sogp"]


@pytest.mark.parametrize("hand_tuned", [False, True], ids=["ml2", "hand_set"])
def test_heteroscedastic_unimap_stays_near_sogp(hand_tuned: bool) -> None:
    """hetero1d: ROGER cuts the one function into an expert per half of the input (and, with
    the hand-set kernel, into the upper and lower halves of its noisy region). Choosing the
    most probable expert and letting the pooled GP stand in for a mode that is one function
    bring it within the issue's 1.5x of SOGP under either kernel; without them it is 2x
    (ML-II) and over 10x (hand-set: a draw now and then takes a sliver expert), online; the
    batch refinement of bench.functions keeps it within the bound."""
    assert _unimap_ratio(SEPARATING, hand_tuned) <= fb.UNIMAP_RATIO
    assert _unimap_ratio(SEPARATING, hand_tuned, refine=False) <= fb.UNIMAP_RATIO
    without = {k: v for k, v in SEPARATING.items() if k not in ("choice", "pooled")}
    assert _unimap_ratio(without, hand_tuned, refine=False) > fb.UNIMAP_RATIO


def test_pooled_gp_needs_the_noise_records_and_the_blend() -> None:
    with pytest.raises(ValueError, match="pooled"):
        ROGERConfig(pooled=3.0)
    with pytest.raises(ValueError, match="pooled"):
        ROGERConfig(pooled=3.0, expert_noise=2.0)
    ROGERConfig(pooled=3.0, expert_noise=2.0, blend=2.0)


def test_mode_choice_predicts_the_most_probable_expert_and_draws_nothing() -> None:
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (150, 1))
    Y = np.where(X < 0, 0.6, -0.6) + 0.05 * rng.normal(size=(150, 1))
    m = ROGER(1, 1, ROGER.Config(w=0.3, noise=0.01, choice="mode"), seed=0)
    m.update_many(X, Y)
    state = m.rng_.bit_generator.state
    probe = np.array([[-0.5], [0.5]])
    first = m.predict_many(probe)[0]
    np.testing.assert_array_equal(first, m.predict_many(probe)[0])
    assert m.rng_.bit_generator.state == state
    p = m.particles_[m.best_particle()]
    for x, y in zip(probe, first, strict=True):
        k = int(np.argmax(m.expert_probabilities(x)))
        m._use_cache(x)
        np.testing.assert_array_equal(y, m._gp_mean_var(x, p.experts[k])[0])


@pytest.mark.parametrize("kind", ["roger", "roger_temporal"])
def test_separating_roger_saves_and_loads_its_new_state(tmp_path: Path, kind: str) -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (120, 2))
    Y = np.where(rng.uniform(size=(120, 1)) < 0.5, 0.7, -0.7) + 0.05 * rng.normal(size=(120, 1))
    klass = learner_class(kind)
    m = klass(2, 1, klass.Config(w=0.3, noise=0.01, **SEPARATING), seed=3)
    m.update_many(X, Y)
    assert m.pooled_ is not None and m.pooled_.size > 0
    m.save(tmp_path / "r.npz")
    back = load_learner(tmp_path / "r.npz")
    probe = rng.uniform(-1, 1, (20, 2))
    np.testing.assert_array_equal(m.predict_many(probe)[0], back.predict_many(probe)[0])
    assert back.pooled_ is not None and back.pooled_noise_ is not None
    assert back.pooled_noise_.zn == m.pooled_noise_.zn  # type: ignore[union-attr]
    m.update_many(X[:30], Y[:30])
    back.update_many(X[:30], Y[:30])
    np.testing.assert_array_equal(m.predict_many(probe)[0], back.predict_many(probe)[0])


@pytest.mark.parametrize("key", ["pooled_Z", "pooledgp_BV", "pooled_sums"])
def test_a_bad_pooled_gp_in_a_saved_file_is_refused(tmp_path: Path, key: str) -> None:
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (60, 1))
    Y = np.sin(3 * X) + 0.05 * rng.normal(size=(60, 1))
    m = ROGER(1, 1, ROGER.Config(w=0.3, noise=0.01, **SEPARATING), seed=0)
    m.update_many(X, Y)
    m.save(tmp_path / "ok.npz")
    with np.load(tmp_path / "ok.npz") as f:
        arrays = dict(f)
    arrays[key] = np.full_like(arrays[key], -1.0 if key != "pooledgp_BV" else np.nan)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(LearnerFormatError):
        load_learner(tmp_path / "bad.npz")
    del arrays[key]
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(LearnerFormatError):
        load_learner(tmp_path / "missing.npz")


def test_gibbs_refinement_keeps_the_new_state_complete() -> None:
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (150, 1))
    Y = np.where(rng.uniform(size=(150, 1)) < 0.5, 0.6, -0.6) + 0.05 * rng.normal(size=(150, 1))
    m = ROGER(1, 1, ROGER.Config(w=0.5, noise=0.01, **SEPARATING), seed=0)
    m.update_many(X, Y)
    m.gibbs_refine(sweeps=2, all_particles=True)
    for p in m.particles_:
        for e in p.experts:
            assert e.joint is not None and e.joint.n == e.n and e.noise is not None
    m.update_many(X[:10], Y[:10])  # and it goes on learning
