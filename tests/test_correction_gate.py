"""Human-Gated tutelage through the Dogged loop with the correction gate: the departure a
watcher sees, the teacher that runs every tick, and what tutelage learns and reports (the
gate itself is tested in tests/test_teacher_gate.py)."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from backend.sim.controllers import make_controller
from research.evaluate_policy import evaluate_task
from research.hyperparams import perception_widths, training_settings
from research.train_batch import make_learner
from research.train_hgc import (
    WatchingTeacher,
    action_departure,
    train_hgc,
)


def _action(**dims: float) -> np.ndarray:
    a = AIBO_ACTUATION.from_unit(np.zeros(len(AIBO_ACTUATION)))
    a[KICK_INDEX] = 0.0
    for name, v in dims.items():
        a[AIBO_ACTUATION.names.index(name)] = v
    return a


def test_departure_is_the_largest_unit_difference_with_the_kick_thresholded() -> None:
    teacher = _action()
    assert action_departure(teacher, teacher) == 0.0
    # walk_turn spans ±WALK_MAX_TURN: half the maximum is half a unit away from 0
    turn_max = AIBO_ACTUATION.high[AIBO_ACTUATION.names.index("walk_turn")]
    assert action_departure(_action(walk_turn=turn_max / 2), teacher) == pytest.approx(0.5)
    # a sub-threshold kick value does nothing on the robot, so it is no departure
    assert action_departure(_action(kick=0.4), teacher) == 0.0
    # a learner that would block where the teacher stands departs by one unit, kick vs block 2
    assert action_departure(_action(kick=-0.6), teacher) == 1.0
    assert action_departure(_action(kick=-0.6), _action(kick=1.0)) == 2.0


def test_watching_teacher_runs_every_tick_and_demonstrates_only_when_on() -> None:
    teacher = WatchingTeacher(make_controller("goalie"))
    p = np.zeros(24)
    p[0:18] = np.tile([-2.0, -2.0, 0.0], 6)  # nothing in view: the goalie sweeps
    with pytest.raises(RuntimeError):
        teacher.set_enabled(True)
        teacher.action(p, 0)  # asked before it watched
    teacher.set_enabled(False)
    a = teacher.watch(p)
    assert teacher.action(p, 0) is None
    # the sweep state advanced while off (a HumanGatedController would not run at all)
    assert teacher.controller.state in ("sweep_left", "sweep_right")
    teacher.set_enabled(True)
    d = teacher.action(p, 1)
    assert d is not None and d.frame == 1 and np.array_equal(d.action, a)


def test_correction_tutelage_learns_only_the_corrected_ticks() -> None:
    res = train_hgc(
        "goalie", "sogp", 0, locations=[5], max_rounds=2, episode_ticks=150, gate="correction"
    )
    assert res.gate == "correction" and res.summary()["gate"] == "correction"
    # a fresh SOGP proposes 0 everywhere: the teacher must take over in the first round
    assert res.rounds[0]["demonstration_ticks"] > 0
    assert res.learner.n_seen_ == res.demonstration_ticks
    assert res.demonstration_ticks < res.ticks  # and hands control back once it agrees
    with pytest.raises(ValueError, match="unknown gate"):
        train_hgc("goalie", "sogp", 0, locations=[5], gate="psychic")


def test_evaluate_task_has_a_hgc_row_with_its_demonstration_ticks() -> None:
    out = evaluate_task("goalie", ["sogp_hgc"], [0], trials=1, locations=[5], max_ticks=150)
    row = out["sogp_hgc"].to_dict()
    (facts,) = row["facts"]
    assert facts["gate"] == "correction" and facts["demonstration_ticks"] > 0
    assert len(row["per_location"]) == 1 and "mse" in row


def test_human_gated_goalie_sogp_gets_its_per_dimension_widths() -> None:
    names = AIBO_PERCEPTION.names
    w = perception_widths(0.2, neck_tilt=0.1, head_pan=0.1)
    assert len(w) == len(names)
    assert {names[i] for i, v in enumerate(w) if v != 0.2} == {"neck_tilt", "head_pan"}
    assert w[names.index("head_pan")] == 0.1
    with pytest.raises(ValueError, match="unknown perception"):
        perception_widths(0.2, neck=0.1)
    # the tutelage's fresh learner takes the Human-Gated overrides, the batch one does not
    res = train_hgc(
        "goalie", "sogp", 0, locations=[5], max_rounds=1, episode_ticks=60, gate="correction"
    )
    assert tuple(res.learner.config.w) == training_settings("goalie", "sogp").hgc_config["w"]
    assert make_learner("goalie", "sogp", 0).config.w == 0.2
    # explicit overrides still win
    res = train_hgc(
        "goalie", "sogp", 0, locations=[5], max_rounds=1, episode_ticks=30, gate="correction", w=0.3
    )
    assert res.learner.config.w == 0.3
