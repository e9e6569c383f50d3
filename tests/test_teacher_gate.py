"""The correction gate and the tutored policy: who acts, and what is learned when."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.loop.policy import LearnedPolicy
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.controllers.subtasks import (
    AQ_PLUS_ACTUATION,
    AQ_PLUS_PERCEPTION,
    AcquirePlus,
    BallApproach,
)
from research import subtask_switching as ss
from research.teacher_gate import CorrectionGate, departure
from research.tutored_policy import TutoredPolicy


def test_departure_is_the_largest_difference() -> None:
    assert departure(np.array([0.1, -0.5, 0.0]), np.array([0.0, 0.2, 0.0])) == pytest.approx(0.7)
    assert departure(np.array([np.nan, 0.0]), np.zeros(2)) == math.inf
    with pytest.raises(ValueError, match="shape"):
        departure(np.zeros(2), np.zeros(3))


def test_gate_takes_over_on_departure_and_hands_back_after_agreement() -> None:
    gate = CorrectionGate(threshold=0.25, hold=3)
    assert gate.want_on(False, 0.1) is False  # agreeing learner keeps control
    assert gate.want_on(False, 0.5) is True  # departs: the teacher takes over
    assert gate.want_on(True, 0.0) is True
    assert gate.want_on(True, 0.0) is True
    assert gate.want_on(True, 0.9) is True  # departs again: the count starts over
    assert [gate.want_on(True, 0.0) for _ in range(3)] == [True, True, False]
    assert gate.want_on(False, float("nan")) is True
    gate.reset()
    assert gate.want_on(False, 0.0) is False
    for bad in ({"threshold": 0.0}, {"hold": 0}):
        with pytest.raises(ValueError):
            CorrectionGate(**bad)  # type: ignore[arg-type]


def _perceptions(n: int = 60) -> list[np.ndarray]:
    """The first ``n`` perceptions of a hand-coded ball approach from location 5."""
    out: list[np.ndarray] = []
    ss.run_subtask_trial(
        BallApproach(), "ba", 5, 0, max_ticks=n, recorder=lambda p, a, _: out.append(p)
    )
    return out


def test_a_learner_that_agrees_is_never_taught() -> None:
    learner = ss.make_learner("sogp", len(AIBO_PERCEPTION), len(AIBO_ACTUATION), 0)
    # The "learned" policy is the teacher itself: it never departs, so nothing is learned.
    tutored = TutoredPolicy(
        BallApproach(), BallApproach(), learner, AIBO_PERCEPTION, AIBO_ACTUATION
    )
    tutored.reset()
    for p in _perceptions():
        tutored.act(p)
    assert tutored.ticks == 60 and tutored.demonstration_ticks == 0 and tutored.switches == 0
    assert learner.n_seen_ == 0


def test_corrections_teach_the_teachers_action() -> None:
    learner = ss.make_learner("sogp", len(AIBO_PERCEPTION), len(AIBO_ACTUATION), 0)
    teacher = BallApproach()
    tutored = TutoredPolicy(
        teacher,
        LearnedPolicy(learner),
        learner,
        AIBO_PERCEPTION,
        AIBO_ACTUATION,
        gate=CorrectionGate(threshold=0.25, hold=5),
    )
    tutored.reset()
    ps = _perceptions()
    acted = [tutored.act(p) for p in ps]
    # An empty GP proposes 0 (no turn), the teacher spins: it takes over at once and acts.
    np.testing.assert_allclose(acted[0], BallApproach().act(ps[0]))
    assert tutored.demonstration_ticks == learner.n_seen_ >= 5
    # What was taught is now proposed: the learner agrees with the teacher at a taught tick.
    again = LearnedPolicy(learner).act(ps[0])
    assert departure(AIBO_ACTUATION.to_unit(again), AIBO_ACTUATION.to_unit(acted[0])) <= 0.25


def test_explicit_state_follows_the_teacher_when_it_acts() -> None:
    learner = ss.make_learner("sogp", len(AQ_PLUS_PERCEPTION), len(AQ_PLUS_ACTUATION), 0)
    learned = ss.StatefulPolicy(learner)
    teacher = AcquirePlus()
    tutored = TutoredPolicy(
        teacher, learned, learner, AQ_PLUS_PERCEPTION, AQ_PLUS_ACTUATION, explicit_state=True
    )
    states: list[tuple[int, int, bool]] = []

    def rec(p: np.ndarray, a: np.ndarray, pol: TutoredPolicy) -> None:
        states.append((pol.teacher.state_index, learned.state, pol.teaching))

    ok, _ = ss.run_subtask_trial(tutored, "aq+", 5, 0, recorder=rec)
    assert ok  # the teacher corrects a blank learner all the way to a trapped ball
    # Wherever the teacher acted, the explicit state it leaves is the teacher's.
    assert all(t == s for t, s, on in states if on)
    assert {t for t, _, _ in states} >= {0, 1}
    with pytest.raises(ValueError, match="explicit_state"):
        TutoredPolicy(
            teacher,
            BallApproach(),
            learner,
            AQ_PLUS_PERCEPTION,
            AQ_PLUS_ACTUATION,
            explicit_state=True,
        )
    with pytest.raises(ValueError, match="spaces"):
        TutoredPolicy(teacher, learned, learner, AIBO_PERCEPTION, AIBO_ACTUATION)
