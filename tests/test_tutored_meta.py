"""Human-Gated tutelage of the §5.3.2 meta-expert policy (research/tutored_meta.py)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.learners.sogp import SOGPConfig
from backend.sim.aibo import BLOCK_TICKS, KICK_TICKS
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from backend.sim.controllers import make_controller
from backend.sim.field_test import Policy, load_locations, run_trial, trial_seed
from research.evaluate_policy import (
    TUTORED_META_ROW,
    TUTORED_ORACLE_ROW,
    evaluate_task,
)
from research.meta_experts import MetaExpertPolicy, MetaExperts, subtask_experts
from research.teacher_gate import CorrectionGate
from research.train_batch import record_demonstrations, training_indices
from research.tutored_meta import TutoredMetaPolicy, motion_ticks, tutor_meta_experts

GP = SOGPConfig(w=0.2, noise=0.1, capacity=100)
N_STATES = len(make_controller("mgs").states)


def _hcc():
    return make_controller("mgs")


def _start(index: int):
    return {loc.index: loc for loc in load_locations()}[index].start


@pytest.fixture(scope="module")
def demos():
    return record_demonstrations("mgs", 1005, locations=[5], max_ticks=900)


@pytest.fixture(scope="module")
def pure(demos) -> MetaExperts:
    X, Y = demos.unit()
    idx = training_indices(demos, "roger")
    return subtask_experts(X[idx], Y[idx], demos.states[idx], N_STATES, GP)


def _empty() -> MetaExperts:
    """Meta-experts that know nothing: every proposal is the GP prior mean (0 in unit scale)."""
    z = np.zeros((0, 24))
    return subtask_experts(z, np.zeros((0, 10)), np.zeros(0, dtype=np.int64), N_STATES, GP)


def test_motion_ticks_of_kick_block_and_walk() -> None:
    a = np.zeros(len(AIBO_ACTUATION))
    assert motion_ticks(a) == 0
    a[KICK_INDEX] = 1.0
    assert motion_ticks(a) == KICK_TICKS - 1
    a[KICK_INDEX] = -1.0
    assert motion_ticks(a) == BLOCK_TICKS - 1


def test_without_a_gate_it_is_the_meta_expert_policy(pure: MetaExperts) -> None:
    """Ungated, the tutored policy acts exactly as §5.3.2's MetaExpertPolicy, tick for tick."""

    def actions(policy: Policy) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        run_trial(
            policy,
            "score",
            _start(5),
            trial_seed(5, 5, 0),
            max_ticks=300,
            recorder=lambda p, a, _pol: out.append(a.copy()),
        )
        return out

    mine = actions(TutoredMetaPolicy(pure, _hcc))
    ref = actions(MetaExpertPolicy(pure, _hcc))
    assert len(mine) == len(ref) > 0
    np.testing.assert_array_equal(np.array(mine), np.array(ref))


def test_the_teacher_takes_over_and_only_its_commanded_ticks_are_collected() -> None:
    """Knowing nothing, the meta-experts depart from the HCC at once: the HCC acts on every
    tick, each of its ticks is collected with its subtask, and the ticks a kick's motion
    plays are neither collected nor counted."""
    policy = TutoredMetaPolicy(_empty(), _hcc, CorrectionGate())
    executed: list[np.ndarray] = []
    shadow = _hcc()  # the same HCC on the same perceptions: what the teacher did
    expected: list[tuple[np.ndarray, int, np.ndarray]] = []

    def rec(p: np.ndarray, a: np.ndarray, _pol: object) -> None:
        executed.append(a.copy())
        expected.append((shadow.act(p), shadow.state_index, p.copy()))

    ok, _, ticks = run_trial(
        policy, "score", _start(10), trial_seed(7, 10, 0), max_ticks=900, recorder=rec
    )
    kicks = [i for i, a in enumerate(executed) if a[KICK_INDEX] > 0.5]
    assert ok and kicks, "the HCC in control should have kicked and scored from location 10"
    busy = set()
    for i in kicks:
        busy.update(range(i + 1, min(i + KICK_TICKS, ticks)))
    commanded = [i for i in range(ticks) if i not in busy]
    assert policy.ticks == policy.demonstration_ticks == len(commanded)
    assert len(policy.collected) == len(commanded)
    for (x, y, state), i in zip(policy.collected, commanded, strict=True):
        np.testing.assert_allclose(y, AIBO_ACTUATION.to_unit(expected[i][0]))
        assert state == expected[i][1]
        np.testing.assert_allclose(x, AIBO_PERCEPTION.to_unit(expected[i][2]))
        np.testing.assert_allclose(AIBO_ACTUATION.from_unit(y), executed[i], atol=1e-12)


def test_tutelage_rounds_collect_rebuild_and_feed_the_learner(demos) -> None:
    X, Y = demos.unit()
    idx = training_indices(demos, "roger")
    fed: list[tuple[np.ndarray, np.ndarray]] = []
    builds: list[int] = []
    finished: list[bool] = []

    def build(Xb: np.ndarray, Yb: np.ndarray, Sb: np.ndarray) -> MetaExperts:
        builds.append(len(Xb))
        return subtask_experts(Xb, Yb, Sb, N_STATES, GP)

    out = tutor_meta_experts(
        "mgs",
        0,
        X[idx],
        Y[idx],
        demos.states[idx],
        build,
        learn=lambda x, y: fed.append((x, y)),
        finish=lambda: finished.append(True),
        rounds=2,
        episode_ticks=300,
        locations=[2, 7],
        stop_share=0.0,
    )
    n = len(idx)
    assert len(out.rounds) == 2 and finished == [True]
    assert out.demonstration_ticks == len(fed) > 0
    assert len(out.X) == len(out.Y) == len(out.states) == n + len(fed)
    np.testing.assert_array_equal(out.X[:n], X[idx])
    np.testing.assert_array_equal(out.X[n:], np.array([f[0] for f in fed]))
    np.testing.assert_array_equal(out.Y[n:], np.array([f[1] for f in fed]))
    # Built before each round and once at the end, each time from every pair so far.
    assert builds[0] == n and builds[-1] == len(out.X) and len(builds) == 3
    assert sum(out.meta.points) == len(out.X)
    assert set(np.unique(out.states[n:])) <= set(range(N_STATES))
    with pytest.raises(ValueError, match="unknown locations"):
        tutor_meta_experts("mgs", 0, X[idx], Y[idx], demos.states[idx], build, locations=[99])
    with pytest.raises(ValueError, match="rounds"):
        tutor_meta_experts("mgs", 0, X[idx], Y[idx], demos.states[idx], build, rounds=0)


def test_the_rows_run_on_the_multimap_scorer_only() -> None:
    with pytest.raises(ValueError, match="mgs"):
        evaluate_task("ugs", [TUTORED_ORACLE_ROW], [0], trials=1, locations=[5], max_ticks=60)


@pytest.mark.slow
def test_tutored_rows_report_their_tutelage() -> None:
    """Both rows on a tiny field test: each reports the ticks the teacher demonstrated, the
    ROGER row its experts, and every pair (batch + collected) reaches the meta-experts."""
    res = evaluate_task(
        "mgs", [TUTORED_ORACLE_ROW, TUTORED_META_ROW], [0], trials=1, locations=[5], max_ticks=600
    )
    for name in (TUTORED_ORACLE_ROW, TUTORED_META_ROW):
        facts = res[name].facts[0]
        assert facts["demonstration_ticks"] > 0
        assert len(facts["rounds"]) >= 1
        assert 0.0 <= res[name].rates[0] <= 1.0
        assert np.isfinite(res[name].mse[0])
    oracle = res[TUTORED_ORACLE_ROW].facts[0]
    assert sum(oracle["meta_points"]) == oracle["batch_points"] + oracle["demonstration_ticks"]
    assert res[TUTORED_META_ROW].facts[0]["experts"] >= 1
