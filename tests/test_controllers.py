"""Hand-coded controllers on hand-built perceptions, and (slow) in the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.sim.aibo_spaces import (
    ABSENT,
    AIBO_ACTUATION,
    BLOCK_THRESHOLD,
    KICK_INDEX,
    KICK_THRESHOLD,
    MOTOR_OFFSET,
    blob_slice,
)
from backend.sim.controllers import CONTROLLERS, make_controller
from backend.sim.controllers.aliasing import aliasing
from backend.sim.controllers.base import CAMERA_VFOV
from backend.sim.controllers.subtasks import (
    AQ_PLUS_ACTUATION,
    AQ_PLUS_PERCEPTION,
    MOUTH_OPEN,
    MOUTH_SHUT,
    NECK_MIN,
)

FWD, SIDE, TURN = 0, 1, 2
NECK, PAN, TILT, MOUTH = 3, 4, 5, 6


def percept(
    ball: tuple[float, float, float] | None = None,
    goal: tuple[float, float, float] | None = None,
    neck: float = math.radians(-25),
    pan: float = 0.0,
    tilt: float = math.radians(5),
    mouth: float = 0.0,
    tail: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    p = np.zeros(24)
    p[:18] = ABSENT * 6
    if ball is not None:
        p[blob_slice("orange")] = ball
    if goal is not None:
        p[blob_slice("yellow")] = goal
    p[MOTOR_OFFSET:] = neck, pan, tilt, mouth, *tail
    return p


def kicks(a: np.ndarray) -> bool:
    return a[KICK_INDEX] > KICK_THRESHOLD


def blocks(a: np.ndarray) -> bool:
    return a[KICK_INDEX] < BLOCK_THRESHOLD


def ball_under_nose() -> np.ndarray:
    # Head well down, ball a little below the image centre: line of sight about -48°.
    return percept(ball=(0.0, -0.2, 0.2), neck=math.radians(-44), tilt=0.0)


# --- interface ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_returns_a_valid_actuation(name):
    c = make_controller(name)
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = percept(
            ball=(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.001, 0.3))
            if rng.random() < 0.7
            else None,
            goal=(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.001, 0.3))
            if rng.random() < 0.5
            else None,
            neck=rng.uniform(-1.3, 0),
            pan=rng.uniform(-1.5, 1.5),
            mouth=rng.uniform(-0.9, 0),
        )
        a = c.act(p)
        assert a.shape == (10,)
        assert AIBO_ACTUATION.contains(a)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_bad_perception_raises_and_leaves_state_alone(name):
    c = make_controller(name)
    c.act(ball_under_nose())
    before = (c.state, dict(vars(c)) if hasattr(c, "__dict__") else None)
    with pytest.raises(ValueError):
        c.act(np.zeros(23))
    bad = ball_under_nose()
    bad[3] = np.nan
    with pytest.raises(ValueError):
        c.act(bad)
    assert c.state == before[0]


def test_unknown_controller_name_is_rejected():
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("striker")


# --- unimap goal scorer (Algorithm 5.1) -----------------------------------------------------


def test_ugs_spins_when_nothing_is_seen():
    a = make_controller("ugs").act(percept())
    assert a[TURN] > 0 and a[FWD] == 0 and a[SIDE] == 0 and not kicks(a)


def test_ugs_circles_right_around_a_lone_ball_keeping_it_centred():
    a = make_controller("ugs").act(percept(ball=(0.3, 0.0, 0.02)))
    assert a[SIDE] < 0  # steps right
    assert a[TURN] < 0  # ball right of centre: turns right to keep it centred


def test_ugs_sidesteps_towards_the_side_that_lines_ball_and_goal_up():
    c = make_controller("ugs")
    goal_right = c.act(percept(ball=(0.0, 0.0, 0.02), goal=(0.5, 0.3, 0.01)))
    goal_left = c.act(percept(ball=(0.0, 0.0, 0.02), goal=(-0.5, 0.3, 0.01)))
    # Parallax: stepping left moves the near ball right in the image, towards a goal there.
    assert goal_right[SIDE] > 0 > goal_left[SIDE]


def test_ugs_approaches_when_lined_up_and_kicks_when_the_ball_is_under_the_chin():
    c = make_controller("ugs")
    far = c.act(percept(ball=(0.02, 0.0, 0.01), goal=(0.0, 0.3, 0.01)))
    assert far[FWD] > 0 and not kicks(far)
    near = c.act(percept(ball=(0.0, -0.8, 0.1), goal=(0.02, 0.4, 0.01)))
    assert kicks(near)
    # Under the chin but the goal is off to the side: no kick.
    assert not kicks(c.act(percept(ball=(0.0, -0.8, 0.1), goal=(0.6, 0.4, 0.01))))


def test_ugs_is_reactive_same_perception_same_action_whatever_came_before():
    rng = np.random.default_rng(1)
    probes = [percept(ball=(0.1, -0.2, 0.03), goal=(0.4, 0.3, 0.01)), percept()]
    c = make_controller("ugs")
    first = [c.act(p) for p in probes]
    for _ in range(100):
        c.act(percept(ball=(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 0.2))))
    for p, a in zip(probes, first, strict=True):
        np.testing.assert_array_equal(c.act(p), a)
    assert c.state is None and c.state_index == 0


# --- multimap goal scorer (Figure 5.4) ------------------------------------------------------


def run_trap(c, p_check: np.ndarray, p_during: np.ndarray | None = None) -> list[str]:
    """Drive a controller in its trap state until it leaves it; returns the states seen."""
    seen = []
    for _ in range(200):
        if c.state != "trap":
            break
        c.act(p_during if p_during is not None else p_check)
        seen.append(c.state)
        if c.trap.state == "check":
            # Feed the check perception through the whole check phase.
            while c.state == "trap" and c.trap.state == "check":
                c.act(p_check)
    return seen


def test_mgs_traps_at_the_ball_and_the_whole_trap_motion_runs_before_aiming():
    c = make_controller("mgs")
    c.act(percept(ball=(0.0, 0.0, 0.01)))
    assert c.state == "seek"
    a = c.act(ball_under_nose())
    assert c.state == "trap"
    assert a[NECK] > NECK_MIN + 0.5  # the head goes up to start the scoop
    # Even with the ball gone from view the trap motion carries on to its end.
    ticks = 0
    while c.trap.state != "check":
        c.act(percept(neck=0.0, tilt=0.7, mouth=MOUTH_OPEN))
        ticks += 1
        assert c.state == "trap"
    assert ticks >= c.trap.lift.ticks + c.trap.scoop.ticks - 2
    # The mouth, told to shut, is held open by the ball: trapped → aim.
    held = percept(ball=(0.0, -0.9, 0.25), neck=NECK_MIN, tilt=0.0, mouth=math.radians(-30))
    while c.state == "trap":
        c.act(held)
    assert c.state == "aim"


def test_mgs_goes_back_to_seek_when_the_trap_check_finds_no_ball():
    c = make_controller("mgs")
    c.act(ball_under_nose())
    shut = percept(neck=NECK_MIN, tilt=0.0, mouth=MOUTH_SHUT)
    while c.state == "trap":
        c.act(shut)
    assert c.state == "seek"


def test_mgs_aims_with_the_ball_then_kicks_when_the_goal_is_centred():
    c = make_controller("mgs")
    c.state = "aim"
    held = dict(neck=c.aim_head.neck_tilt, tilt=c.aim_head.head_tilt, mouth=math.radians(-30))
    a = c.act(percept(ball=(0.0, -0.9, 0.25), goal=(-0.6, 0.5, 0.01), **held))
    assert c.state == "aim" and a[TURN] > 0 and a[FWD] == 0 and not kicks(a)
    a = c.act(percept(ball=(0.0, -0.9, 0.25), goal=(0.0, 0.5, 0.01), **held))
    assert c.state == "kick" and kicks(a)
    # One kick command, then stand still while the kick motion plays, then seek again.
    after = [c.act(percept(ball=(0.0, -0.9, 0.25), **held)) for _ in range(c.kick_ticks - 1)]
    assert c.state == "kick" and not any(kicks(x) for x in after)
    assert all(np.all(x[:3] == 0) for x in after)
    c.act(percept())
    assert c.state == "seek"


def test_mgs_answers_one_perception_with_different_actions_in_different_states():
    """The perceptual aliasing of §5.2 in miniature: seek's last tick vs trap's first."""
    c = make_controller("mgs")
    # Seek, just short of the stop line: the head is told to look down.
    p_seek = percept(ball=(0.0, -0.1, 0.2), neck=math.radians(-42), tilt=0.0)
    a_seek = c.act(p_seek)
    assert c.state == "seek"
    a_trap = c.act(ball_under_nose())
    assert c.state == "trap"
    assert np.linalg.norm(p_seek - ball_under_nose()) < 0.15
    assert abs(a_seek[NECK] - a_trap[NECK]) > 0.6


# --- subtasks -------------------------------------------------------------------------------


def test_ba_spins_then_walks_to_the_ball_and_stops_under_it():
    c = make_controller("ba")
    assert c.act(percept())[TURN] > 0
    far = c.act(percept(ball=(0.0, 0.0, 0.005), neck=-0.2, tilt=0.0))
    assert far[FWD] > 0.1
    below = c.act(percept(ball=(0.0, -0.6, 0.02), neck=-0.4, tilt=0.0))
    assert below[NECK] < -0.4  # lowers the head to keep the ball in view
    stop = c.act(ball_under_nose())
    assert stop[FWD] == 0 and stop[TURN] == pytest.approx(0, abs=0.05)


def test_bt_moves_only_the_head_towards_the_ball():
    c = make_controller("bt")
    a = c.act(percept(ball=(0.5, 0.5, 0.01), neck=-0.5, pan=0.2, tilt=0.0))
    assert a[PAN] < 0.2 and a[NECK] > -0.5
    assert np.all(a[:3] == 0) and not kicks(a) and not blocks(a)
    # Centred ball: the head stays where it is.
    a = c.act(percept(ball=(0.0, 0.0, 0.01), neck=-0.5, pan=0.2, tilt=0.0))
    assert a[PAN] == pytest.approx(0.2) and a[NECK] == pytest.approx(-0.5)


def test_ht_head_mirrors_the_tail():
    c = make_controller("ht")
    left = c.act(percept(tail=(0.5, 1.0)))
    right = c.act(percept(tail=(0.5, -1.0)))
    assert left[PAN] > 0.5 > -0.5 > right[PAN]
    assert np.all(left[:3] == 0)


def test_gc_spins_for_the_goal_charges_and_stops_when_it_fills_the_view():
    c = make_controller("gc")
    assert c.act(percept())[TURN] > 0
    assert c.act(percept(goal=(0.0, 0.2, 0.05)))[FWD] > 0.1
    assert c.act(percept(goal=(0.0, 0.0, 0.5)))[FWD] == 0


def test_aq_plus_exposes_the_state_the_aq_perception_hides():
    c = make_controller("aq+")
    p = ball_under_nose()
    before = c.augment(p)
    c.act(p)
    after = c.augment(p)
    assert before.shape == after.shape == (25,)
    np.testing.assert_array_equal(before[:24], after[:24])
    assert before[24] != after[24]  # seek (0) vs trap (1)
    assert c.augment_action(np.zeros(10))[10] == c.state_index == 1
    assert AQ_PLUS_PERCEPTION.contains(after) and len(AQ_PLUS_ACTUATION) == 11
    assert AQ_PLUS_ACTUATION.contains(c.augment_action(c.act(p)))


# --- goalie (§5.4) --------------------------------------------------------------------------


def test_goalie_sweeps_its_head_both_ways_until_it_sees_the_ball():
    c = make_controller("goalie")
    pan, neck, pans, necks = 0.0, 0.0, [], []
    for _ in range(80):
        a = c.act(percept(pan=pan, neck=neck, tilt=0.0))
        assert a[FWD] == 0 and a[TURN] == 0
        pan, neck = a[PAN], a[NECK]  # an ideal head reaches its target
        pans.append(pan)
        necks.append(neck)
    assert max(pans) > math.radians(70) and min(pans) < -math.radians(70)
    assert max(necks) - min(necks) > math.radians(20)  # looks far one way, near the other
    assert c.state in ("sweep_left", "sweep_right")


def test_goalie_turns_to_the_ball_blocks_when_close_and_clears_when_very_close():
    c = make_controller("goalie")
    far = c.act(percept(ball=(0.5, 0.2, 0.002), pan=0.3, neck=-0.3, tilt=0.0))
    assert c.state == "track" and far[TURN] > 0 and not blocks(far) and not kicks(far)
    close = c.act(percept(ball=(0.0, 0.0, 0.06), neck=-0.3, tilt=0.0))
    assert blocks(close)
    under = c.act(percept(ball=(0.0, -0.5, 0.3), neck=NECK_MIN + 0.1, tilt=0.0))
    assert kicks(under)


# --- aliasing measure -----------------------------------------------------------------------


def test_aliasing_counts_same_perception_different_action_only():
    X = np.repeat(np.stack([percept(ball=(x, 0.0, 0.05)) for x in np.linspace(-1, 1, 20)]), 2, 0)
    Y = np.zeros((40, 10))
    rep = aliasing(X, Y)
    assert rep.close_pairs == 40 and rep.aliased_pairs == 0
    Y[0::2, TURN], Y[1::2, TURN] = -1.0, 1.0  # every duplicate pair now disagrees on the turn
    rep = aliasing(X, Y, states=np.tile([0, 1], 20))
    assert rep.aliased_pairs == 40 and rep.aliased_fraction == 1.0 and rep.cross_state == 40
    # Far-apart perceptions never conflict, however different their actions.
    assert aliasing(X[::2], Y[::2] * np.arange(20)[:, None]).aliased_pairs == 0
    with pytest.raises(ValueError):
        aliasing(X[:, :20], Y)
    with pytest.raises(ValueError):
        aliasing(X, Y, radius=0)


def test_camera_constant_is_sane():
    assert 0 < CAMERA_VFOV < math.pi / 2


# --- subtasks in the simulator --------------------------------------------------------------


def run_in_sim(name, start, ticks):
    from backend.sim.aibo import AiboSoccer

    env = AiboSoccer()
    p = env.reset(seed=0, start=start)
    c = make_controller(name)
    events = []
    for _ in range(ticks):
        p = env.step(c.act(p))
        events += env.info()["events"]
    return env, c, p, events


def test_in_sim_ba_finds_and_reaches_the_ball_and_aq_traps_it():
    from backend.sim.field import Start

    start = Start(robot_x=-1, robot_y=0.5, robot_heading=2.0, ball_x=0.3, ball_y=-0.4)
    env, c, p, events = run_in_sim("ba", start, 600)
    lx, ly = env.robot.ball_local()
    assert 0.15 < lx < 0.33 and abs(ly) < 0.05  # right under the nose
    assert c.act(p)[FWD] == 0  # and it knows: stopped
    assert "trap" not in events  # BA approaches with the mouth open: it never traps
    for name in ("aq", "aq+"):
        env, c, _, events = run_in_sim(name, start, 900)
        assert c.state == "hold" and env.info()["ball_held"] and "trap" in events


def test_in_sim_tr_locks_a_ball_in_front_and_senses_it_with_the_mouth():
    from backend.sim.field import Start

    env, c, p, _ = run_in_sim("tr", Start(robot_x=-1, ball_x=-0.75), 200)
    assert c.state == "locked" and env.info()["ball_held"]
    assert p[MOTOR_OFFSET + 3] < c.locked_mouth  # the ball holds the mouth open


def test_in_sim_gc_stops_in_front_of_the_goal_bt_centres_the_ball_ht_mirrors():
    from backend.sim.field import Start

    env, c, p, _ = run_in_sim("gc", Start(robot_x=-1, robot_y=0.5, robot_heading=2.5), 1500)
    r = env.true_state()["robot"]
    assert r["x"] > 1.5 and abs(r["y"]) < 0.4 and p[blob_slice("yellow")][2] > c.stop_size
    env, c, p, _ = run_in_sim("bt", Start(robot_x=-1, robot_heading=0.4), 60)
    bx, by, bs = p[blob_slice("orange")]
    assert bs > 0 and abs(bx) < 0.05 and abs(by) < 0.05
    assert env.true_state()["robot"]["heading"] == pytest.approx(0.4, abs=0.02)  # head only
    env, c, p, _ = run_in_sim("ht", Start(), 100)
    neck, pan, _, _, tail_tilt, tail_pan = p[MOTOR_OFFSET:]
    assert np.sign(pan) == np.sign(tail_pan) and abs(pan) > 0.5
    assert neck > -0.3 and tail_tilt > 0.7  # tail up → head up
