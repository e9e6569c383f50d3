"""LearnedPolicy adapter, thinning, the scripted gate and the batch protocol's plumbing."""

from __future__ import annotations

import numpy as np
import pytest

from backend.learners import learner_class
from backend.loop.policy import LearnedPolicy, threshold_discrete
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from backend.sim.field_test import run_field_test
from backend.sim.spaces import SpaceError
from research.train_batch import (
    Demonstrations,
    record_demonstrations,
    thin_per_state,
    train_on,
)
from research.train_hgc import ConfidenceGate


class Recording:
    """Stands in for a learner: records its inputs and returns a fixed unit-scaled output."""

    kind = "recording"

    def __init__(self, y: np.ndarray, conf: float = 0.7) -> None:
        self.in_dim, self.out_dim = 24, 10
        self.y, self.conf = np.asarray(y, float), conf
        self.seen: list[np.ndarray] = []

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        self.seen.append(np.array(x))
        return self.y.copy(), self.conf


def test_policy_scales_in_and_out() -> None:
    y = np.linspace(-0.9, 0.9, 10)
    y[KICK_INDEX] = 0.0
    learner = Recording(y)
    pol = LearnedPolicy(learner)  # type: ignore[arg-type]
    p = AIBO_PERCEPTION.from_unit(np.linspace(-1, 1, 24))
    a = pol.act(p)
    np.testing.assert_allclose(learner.seen[0], np.linspace(-1, 1, 24), atol=1e-12)
    expect = AIBO_ACTUATION.from_unit(y)
    np.testing.assert_allclose(a[:KICK_INDEX], expect[:KICK_INDEX], atol=1e-12)
    assert a[KICK_INDEX] == 0.0
    assert pol.last_confidence == pytest.approx(0.7)
    assert pol.predictions == 1


@pytest.mark.parametrize(
    ("raw", "expect"), [(0.51, 1.0), (0.5, 0.0), (0.2, 0.0), (-0.49, 0.0), (-0.51, -1.0)]
)
def test_kick_thresholds(raw: float, expect: float) -> None:
    a = np.zeros(10)
    a[KICK_INDEX] = raw
    out = threshold_discrete(a, AIBO_ACTUATION)
    assert out[KICK_INDEX] == expect
    assert a[KICK_INDEX] == raw  # input untouched
    np.testing.assert_array_equal(out[:KICK_INDEX], a[:KICK_INDEX])


def test_policy_clips_and_guards_nan() -> None:
    pol = LearnedPolicy(Recording(np.full(10, 5.0)))
    a = pol.act(np.zeros(24))
    np.testing.assert_allclose(a[:KICK_INDEX], AIBO_ACTUATION.high[:KICK_INDEX])
    assert a[KICK_INDEX] == 1.0
    bad = LearnedPolicy(Recording(np.full(10, np.nan)))
    a = bad.act(np.zeros(24))
    assert np.all(np.isfinite(a)) and bad.last_confidence == 0.0


def test_policy_rejects_bad_input() -> None:
    learner = Recording(np.zeros(10))
    pol = LearnedPolicy(learner)
    with pytest.raises(SpaceError):
        pol.act(np.zeros(23))
    with pytest.raises(SpaceError):
        pol.act(np.full(24, np.nan))
    assert learner.seen == [] and pol.predictions == 0
    with pytest.raises(ValueError, match="spaces"):
        LearnedPolicy(learner_class("sogp")(3, 10))


def test_thin_per_state_bounds_each_state() -> None:
    states = np.array([0] * 100 + [1] * 5 + [2] * 40)
    idx = thin_per_state(states, 10)
    counts = np.bincount(states[idx])
    assert list(counts) == [10, 5, 10]
    assert np.all(np.diff(idx) > 0)
    # evenly spread: the first and last tick of a long state are kept
    assert 0 in idx and 99 in idx
    with pytest.raises(ValueError):
        thin_per_state(states, 0)


def test_gate_hysteresis() -> None:
    g = ConfidenceGate(on_below=0.3, off_above=0.8, hold=3)
    assert g.want_on(False, 0.1) is True  # unknown situation: demonstrate
    assert g.want_on(True, 0.5) is True  # not yet confident
    assert [g.want_on(True, 0.9) for _ in range(3)] == [True, True, False]
    g.reset()
    assert g.want_on(False, 0.5) is False  # between the limits the learner keeps control
    assert g.want_on(False, float("nan")) is True
    with pytest.raises(ValueError):
        ConfidenceGate(on_below=0.9, off_above=0.5)


def test_sogp_policy_reproduces_demonstrated_goalie_actions() -> None:
    """Trained on two short goalie demonstrations, SOGP's actions on held-out ticks of the
    same locations are close to the HCC's, and the policy runs in the field test."""
    demos = record_demonstrations("goalie", 5, locations=[5, 10], max_ticks=300)
    held = record_demonstrations("goalie", 6, locations=[5, 10], max_ticks=300)
    # a trial ends early once the shot is saved
    assert 100 < len(demos) <= 600 and demos.perceptions.shape == (len(demos), 24)
    learner, n, _ = train_on(demos, "sogp", 0)
    assert n == len(demos)
    Xh, Yh = held.unit()
    pred, _ = learner.predict_many(Xh)
    mse = float(np.mean((pred - Yh) ** 2))
    zero = float(np.mean(Yh**2))
    assert mse < 0.25 * zero
    res = run_field_test(
        lambda: LearnedPolicy(learner), "goalie", 1, 0, locations=[5], max_ticks=200
    )
    assert res.attempts == 1 and res.controller == "sogp"


def test_train_on_rejects_wrong_task() -> None:
    from research.train_batch import train_batch

    d = Demonstrations("ugs", np.zeros((1, 24)), np.zeros((1, 10)), np.zeros(1, int), 0, 0.0)
    with pytest.raises(ValueError, match="ugs"):
        train_batch("mgs", "sogp", demos=d)
    with pytest.raises(ValueError, match="unknown learner"):
        train_on(d, "knn", 0)
