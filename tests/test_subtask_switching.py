"""The subtask switching study (thesis §5.2.4): its pattern, its parts and its command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.sim.aibo_spaces import AIBO_PERCEPTION
from research import subtask_switching as ss

pytestmark = pytest.mark.slow  # research runs of several seconds each: not in test-fast

QUICK = [2, 5, 7, 10]


@pytest.fixture(scope="module")
def quick_study() -> dict:
    return ss.run_study([0], QUICK, 1, mse=False, hgc=False)


@pytest.fixture(scope="module")
def aq_plus_demos() -> ss.SubtaskDemonstrations:
    return ss.record_subtask("aq+", 1000, QUICK)


def test_the_thesis_pattern_holds(quick_study: dict) -> None:
    rate = {r: quick_study["success"][r]["batch"]["mean"] for r in ss.ROWS}
    hcc = {r: quick_study["success"][r]["hcc"]["mean"] for r in ss.ROWS}
    assert all(h >= 0.75 for h in hcc.values()), hcc
    # Each subtask alone is learnt, and so is their chain under the hand-coded switch ...
    assert rate["ba"] >= 0.75 and rate["tr"] >= 0.75 and rate["chained"] >= 0.75, rate
    # ... but not the FSM that contains the switch: the transition is the problem.
    assert rate["aq"] <= 0.25, rate
    assert rate["chained"] - rate["aq"] >= 0.5, rate


def test_every_trial_is_counted(quick_study: dict) -> None:
    for row in ss.ROWS:
        for who in ("hcc", "batch"):
            r = quick_study["success"][row][who]
            assert r["trials"] == len(QUICK)
            assert 0 <= r["successes"] <= r["trials"]
            assert r["mean"] == pytest.approx(r["successes"] / r["trials"])


def test_demonstrations_record_state_before_and_after(
    aq_plus_demos: ss.SubtaskDemonstrations,
) -> None:
    d = aq_plus_demos
    assert len(d) == len(d.states) == len(d.before) == len(d.episode)
    same = d.episode[1:] == d.episode[:-1]
    # The state perceived in on a tick is the one the previous tick's action left.
    assert np.array_equal(d.before[1:][same], d.states[:-1][same])
    assert ((d.states[:-1] == 0) & (d.states[1:] == 1) & same).any()
    X, Y = d.learning_pairs()
    assert X.shape == (len(d), 25) and Y.shape == (len(d), 11)
    assert np.all(np.abs(X) <= 1 + 1e-9) and np.all(np.abs(Y) <= 1 + 1e-9)


def test_the_transition_is_aliased(aq_plus_demos: ss.SubtaskDemonstrations) -> None:
    a = ss.transition_aliasing(aq_plus_demos, 0.2)
    assert a["transitions"] >= len(QUICK)
    # Inputs either side of the switch are far more alike than the actions demonstrated
    # there, and the explicit state pulls them apart.
    assert a["input_similarity"]["mean"] > 5 * a["output_similarity"]["mean"]
    assert a["input_similarity_with_state"]["mean"] < a["input_similarity"]["mean"]


def test_stateful_policy_feeds_its_predicted_subtask_back(
    aq_plus_demos: ss.SubtaskDemonstrations,
) -> None:
    d = aq_plus_demos
    learner = ss.train_subtask(d, "sogp", 0)
    policy = ss.StatefulPolicy(learner)
    # Replayed along a demonstration (the learner's own training inputs, so it is sure),
    # the fed-back subtask follows the demonstrator's through the switch to the trap.
    ep = d.episode == 0
    seen = []
    for p in d.perceptions[ep]:
        policy.act(p)
        seen.append(policy.state)
    assert set(seen) <= {0, 1, 2}
    assert seen[0] == 0 and 1 in seen
    agree = np.mean(np.array(seen) == d.states[ep])
    assert agree >= 0.8, agree
    # Where it is unsure, it keeps the subtask it is in.
    policy.state = 2
    far = d.perceptions[0].copy()
    far[:18] = AIBO_PERCEPTION.high[:18]  # every blob huge, in one corner: never demonstrated
    policy.act(far)
    assert policy.last_confidence < policy.switch_confidence
    assert policy.state == 2
    policy.reset()
    assert policy.state == 0


def test_hgc_corrections_teach_aq_plus(quick_study: dict) -> None:
    # Two rounds of tutelage from the quick locations, under the tutelage seed.
    tu = ss.tutor_subtask("aq+", 0 + ss.HGC_SEED_OFFSET, QUICK, max_rounds=2)
    assert [r["round"] for r in tu.rounds] == [1, 2]
    first, second = tu.rounds
    # The blank learner is corrected most of the time at first, less once it has learnt.
    assert first["demonstration_ticks"] > 0.5 * first["ticks"]
    assert second["demonstration_ticks"] < first["demonstration_ticks"]
    assert tu.demonstration_ticks == tu.learner.n_seen_
    res = ss._field_test(lambda: ss.learned_policy("aq+", tu.learner), "aq+", 0, QUICK, 1)
    batch = quick_study["success"]["aq+"]["batch"]["mean"]
    # Where one batch demonstration per location does not teach AQ+, corrections do.
    assert res.rate >= 0.75 and res.rate - batch >= 0.5, (res.rate, batch)


def test_state_scale_narrows_only_the_state_dimension() -> None:
    gp = ss.make_learner("sogp", 25, 11, 0, state_scale=4.0)
    w = np.asarray(gp.config.w)
    assert w.shape == (25,) and np.all(w[:24] == 0.2) and w[24] == pytest.approx(0.05)
    assert ss.state_step_similarity(1.0, 0.2, 25) == pytest.approx(np.exp(-0.5))
    with pytest.raises(ValueError, match="state_scale"):
        ss.make_learner("lwpr", 25, 11, 0, state_scale=4.0)


def test_cross_validation_reports_held_out_error() -> None:
    demos = ss.record_subtask("ba", 1000, QUICK[:2])
    r = ss.cross_validated(demos, "sogp", 0, folds=3)
    assert 0 <= r["train_mse"] <= r["test_mse"] < 0.2
    assert 0 <= r["test_confidence"] <= 1
    with pytest.raises(ValueError, match="too few"):
        ss.cross_validated(
            ss.SubtaskDemonstrations(
                "ba",
                demos.perceptions[:2],
                demos.actions[:2],
                demos.states[:2],
                demos.before[:2],
                demos.episode[:2],
            ),
            "sogp",
            0,
        )


def test_unknown_tasks_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown subtask"):
        ss.demonstrator("kick")
    with pytest.raises(ValueError, match="unknown subtask"):
        ss.run_subtask_trial(ss.demonstrator("ba"), "kick", 1, 0)


def test_command_prints_json_last(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--quick", "--no-mse", "--locations", "5", "--hgc-rounds", "1", "--json"]
    assert ss.main([*argv, "--switch-up", "0.25"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    res = json.loads(last)
    assert res["switch_up"] == 0.25
    assert res["locations"] == [5] and res["seeds"] == [0]
    assert res["protocols"] == ["batch", "hgc"] and res["hgc_rounds"] == 1
    assert set(res["success"]) == {*ss.ROWS, "aq+x4"}
    for row, by in res["success"].items():
        assert set(by) == {"hcc", "batch", "hgc"}
        assert by["hgc"]["trials"] == 1 and len(by["hgc"]["demonstration_ticks"]) == 1
        assert by["hgc"]["demonstration_ticks"][0] > 0, row


@pytest.mark.parametrize(
    "argv",
    [
        ["--locations", "x"],
        ["--trials", "0"],
        ["--hgc-rounds", "0"],
        ["--state-scales", "0"],
        ["--switch-up", "0"],
        ["--switch-up", "0.7"],
    ],
)
def test_command_usage_errors(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        ss.main(argv)
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err


class _FixedSubtask:
    """A learner double whose prediction is fixed: a zero action and subtask ``v``."""

    in_dim = len(ss.AQ_PLUS_PERCEPTION)
    out_dim = len(ss.AQ_PLUS_ACTUATION)

    def __init__(self) -> None:
        self.v = 0.0

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        out = np.zeros(self.out_dim)
        out[-1] = self.v
        y = ss.AQ_PLUS_ACTUATION.to_unit(ss.AQ_PLUS_ACTUATION.clip(out))
        y[:-1] = 0.0
        return y, 0.99


def test_a_move_up_needs_only_switch_up_and_down_is_plain_rounding(
    aq_plus_demos: ss.SubtaskDemonstrations,
) -> None:
    learner = _FixedSubtask()
    policy = ss.StatefulPolicy(learner)  # type: ignore[arg-type]
    assert policy.switch_up == ss.SWITCH_UP == 0.3
    p = aq_plus_demos.perceptions[0]

    def step(state: int, v: float) -> int:
        policy.state, learner.v = state, v
        policy.act(p)
        return policy.state

    assert step(0, 0.25) == 0
    assert step(0, 0.3) == 1  # plain rounding would stay in seek
    assert step(1, 1.35) == 2
    assert step(1, 0.6) == 1
    assert step(1, 0.4) == 0  # down: rounding
    assert step(2, 2.4) == 2
    plain = ss.StatefulPolicy(learner, switch_up=0.5)  # type: ignore[arg-type]
    plain.state, learner.v = 0, 0.45
    plain.act(p)
    assert plain.state == 0
    for bad in (0.0, 0.6):
        with pytest.raises(ValueError, match="switch_up"):
            ss.StatefulPolicy(learner, switch_up=bad)  # type: ignore[arg-type]


def test_the_switching_threshold_reaches_every_aq_plus_policy(
    aq_plus_demos: ss.SubtaskDemonstrations,
) -> None:
    learner = ss.train_subtask(aq_plus_demos, "sogp", 0)
    assert ss.learned_policy("aq+", learner).switch_up == ss.SWITCH_UP  # type: ignore[attr-defined]
    assert ss.learned_policy("aq+", learner, switch_up=0.5).switch_up == 0.5  # type: ignore[attr-defined]
    makers = ss._row_makers({"aq+": learner, "ba": learner, "tr": learner}, 0.2)
    assert makers["aq+"][1]().switch_up == 0.2  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="switch_up"):
        ss.run_study([0], [5], 1, mse=False, hgc=False, switch_up=0.0)
