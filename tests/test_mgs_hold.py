"""The holding multimap scorer (``mgs_hold``) does what the MGS HCC does, holding the kick."""

from __future__ import annotations

import numpy as np
import pytest

from backend.sim.aibo import KICK_TICKS, AiboSoccer
from backend.sim.aibo_spaces import KICK_INDEX
from backend.sim.controllers import make_controller
from backend.sim.controllers.mgs import MultimapGoalScorer
from backend.sim.field_test import FIELD_TEST_CONFIG, load_locations, trial_seed
from research.train_batch import commanded_ticks, record_demonstrations, training_indices


def _lockstep(location: int, seed: int, ticks: int) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Both HCCs side by side in two identical worlds; their actions and kick events."""
    envs = [AiboSoccer(FIELD_TEST_CONFIG) for _ in range(2)]
    hccs = [make_controller("mgs"), make_controller("mgs_hold")]
    start = load_locations()[location - 1].start
    ps = [env.reset(seed=trial_seed(seed, location, 0), start=start) for env in envs]
    acts: list[list[np.ndarray]] = [[], []]
    kicks = [0, 0]
    for _ in range(ticks):
        for k in range(2):
            a = np.asarray(hccs[k].act(ps[k]), dtype=float)
            acts[k].append(a)
            ps[k] = envs[k].step(a)
            kicks[k] += envs[k].info()["events"].count("kick")
        np.testing.assert_array_equal(ps[0], ps[1])  # the hold changes nothing the robot does
        if "goal" in envs[0].info()["events"]:
            break
    return np.array(acts[0]), np.array(acts[1]), kicks[0], kicks[1]


def test_holding_the_kick_changes_nothing_but_the_command() -> None:
    assert MultimapGoalScorer.kick_motion_ticks == KICK_TICKS
    plain, held, kicks_plain, kicks_held = _lockstep(5, 0, 1800)
    k_plain = plain[:, KICK_INDEX] > 0.5
    k_held = held[:, KICK_INDEX] > 0.5
    shots = int(k_plain.sum())
    assert shots >= 1 and kicks_plain == kicks_held == shots  # no second motion from the hold
    assert int(k_held.sum()) == shots * KICK_TICKS
    starts = np.flatnonzero(k_plain)
    for s in starts:
        assert k_held[s : s + KICK_TICKS].all() and not k_held[s + KICK_TICKS]
    # Every other command is the same.
    other = np.delete(np.arange(plain.shape[1]), KICK_INDEX)
    np.testing.assert_array_equal(plain[:, other], held[:, other])
    # The held ticks are commanded ticks (consistent with the motion); the ignored ones not.
    assert commanded_ticks(held).sum() == len(held)
    assert commanded_ticks(plain).sum() == len(plain) - shots * (KICK_TICKS - 1)


def test_study_demonstrations_with_the_holding_demonstrator() -> None:
    demos = record_demonstrations("mgs", 1000, locations=[5], demonstrator="mgs_hold")
    kick = demos.actions[:, KICK_INDEX] > 0.5
    starts = np.flatnonzero(kick & ~np.r_[False, kick[:-1]])
    assert len(starts) >= 1 and int(kick.sum()) == len(starts) * KICK_TICKS
    # Every held tick is kept for training (it agrees with the motion), labelled "kick".
    idx = training_indices(demos, "roger")
    assert np.isin(np.flatnonzero(kick), idx).all()
    assert (demos.states[kick] == MultimapGoalScorer.states.index("kick")).all()
    with pytest.raises(ValueError, match="FSM states"):
        record_demonstrations("ugs", 1000, locations=[5], demonstrator="mgs_hold")
    with pytest.raises(ValueError, match="unknown controller"):
        record_demonstrations("mgs", 1000, locations=[5], demonstrator="striker")
