"""The cheap temporal baseline of issue 20: SOGP with the previous applied action appended
(research/learners/prev_action.py), in the study's rows."""

from __future__ import annotations

import numpy as np

from backend.learners.kernels import RBF
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from research.evaluate_policy import default_rows
from research.learners.episodes import policy_for
from research.learners.prev_action import (
    PrevActionPolicy,
    SOGPPrevAction,
    previous_actions,
)
from research.tasks import TASKS
from research.train_batch import Demonstrations, train_on


class _Spy:
    """Stands in for the inner SOGP: records the inputs it is given."""

    def __init__(self, out: np.ndarray) -> None:
        self.out = out
        self.seen: list[np.ndarray] = []

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        self.seen.append(np.array(x))
        return self.out.copy(), 0.5

    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        self.seen.append(np.array(x))

    def update_many(self, X: np.ndarray, Y: np.ndarray) -> None:
        self.seen.extend(np.array(X))


def _model(**cfg) -> SOGPPrevAction:
    return SOGPPrevAction(
        len(AIBO_PERCEPTION), len(AIBO_ACTUATION), SOGPPrevAction.Config(w=0.2, **cfg)
    )


def test_a_row_of_every_task() -> None:
    for task in TASKS:
        assert "sogp_prev_action" in default_rows(task)


def test_previous_actions_follow_the_stream_and_restart_each_episode() -> None:
    Y = np.arange(10, dtype=float).reshape(5, 2)
    P = previous_actions(Y, np.array([0, 0, 0, 1, 1]), -0.5)
    np.testing.assert_array_equal(P, [[-0.5, -0.5], [0, 1], [2, 3], [-0.5, -0.5], [6, 7]])


def test_the_perception_kernel_is_sogps_and_the_action_gets_its_own_width() -> None:
    m = _model(action_w=0.5)
    k = RBF(m.inner_config().w, 34)
    rng = np.random.default_rng(0)
    x, x2 = rng.uniform(-1, 1, (2, 24))
    a, a2 = rng.uniform(-1, 1, (2, 10))
    both = float(k.vector(np.concatenate([x2, a2])[None], np.concatenate([x, a]))[0])
    alone = float(RBF(0.2, 24).vector(x2[None], x)[0]) * float(RBF(0.5, 10).vector(a2[None], a)[0])
    assert abs(both - alone) < 1e-12


def test_prediction_appends_exactly_the_previous_applied_action_and_resets_each_episode() -> None:
    m = _model()
    raw = np.full(10, 0.3)
    raw[KICK_INDEX] = 0.9  # the policy thresholds the kick dimension to "kick"
    m.inner_ = _Spy(raw)  # type: ignore[assignment]
    policy = policy_for(m)
    assert isinstance(policy, PrevActionPolicy)
    rng = np.random.default_rng(1)
    p1, p2, p3 = (AIBO_PERCEPTION.from_unit(rng.uniform(-1, 1, 24)) for _ in range(3))
    policy.reset()
    a1 = policy.act(p1)
    policy.act(p2)
    seen = m.inner_.seen  # type: ignore[attr-defined]
    np.testing.assert_allclose(seen[0], np.concatenate([AIBO_PERCEPTION.to_unit(p1), np.zeros(10)]))
    applied = AIBO_ACTUATION.to_unit(a1)
    assert applied[KICK_INDEX] != raw[KICK_INDEX]  # the applied action, not the raw output
    np.testing.assert_allclose(seen[1], np.concatenate([AIBO_PERCEPTION.to_unit(p2), applied]))
    policy.reset()  # a new trial: nothing was applied before it
    policy.act(p3)
    np.testing.assert_allclose(seen[2][24:], np.zeros(10))


def test_batch_training_pairs_each_kept_tick_with_the_recorded_previous_action() -> None:
    n = 12
    rng = np.random.default_rng(2)
    X = AIBO_PERCEPTION.from_unit(rng.uniform(-1, 1, (n, 24)))
    Y = AIBO_ACTUATION.from_unit(rng.uniform(-1, 1, (n, 10)))
    Y[:, KICK_INDEX] = 0.0
    episodes = np.repeat([0, 1], n // 2)
    demos = Demonstrations("ugs", X, Y, np.zeros(n, int), 0, 0.0, episodes)
    learner, count, _ = train_on(demos, "sogp_prev_action", 0, max_points_per_state=4)
    assert isinstance(learner, SOGPPrevAction) and count == 4 and learner.n_seen_ == 4
    # Retrain into a spy to read the inputs: kept ticks 0, 4, 7, 11 of the stream.
    spy = _Spy(np.zeros(10))
    learner.inner_ = spy  # type: ignore[assignment]
    Xu, Yu = demos.unit()
    keep = np.array([0, 4, 7, 11])
    learner.update_demonstrations(Xu, Yu, episodes, keep)
    for got, i in zip(spy.seen, keep, strict=True):
        prev = np.zeros(10) if i in (0, 6) else Yu[i - 1]
        np.testing.assert_allclose(got, np.concatenate([Xu[i], prev]))
    np.testing.assert_array_equal(learner.prev_, np.zeros(10))  # ready for an episode


def test_an_update_then_a_prediction_learn_from_the_last_demonstrated_action() -> None:
    m = SOGPPrevAction(1, 1, SOGPPrevAction.Config(w=0.3, noise=0.01, action_w=0.3))
    # y = the previous action's sign flipped: an alternating sequence x-independent
    prev = 0.0
    for t in range(60):
        y = 0.8 if t % 2 == 0 else -0.8
        m.update([0.1], [y])
        prev = y
    assert np.allclose(m.prev_, [prev])
    m.begin_episode()
    m.observe_applied([0.8])
    assert m.predict([0.1])[0][0] < -0.5
    assert m.predict([0.1])[0][0] > 0.5  # its own output became the previous action
