import math

import numpy as np
import pytest

from backend.sim import aibo
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.aibo_spaces import ABSENT, AIBO_ACTUATION, AIBO_PERCEPTION, MOTORS, blob_slice
from backend.sim.field import BALL_RADIUS, GOAL_LINE_X, Start
from backend.sim.spaces import SpaceError

CHIN = aibo.CHIN_ANCHOR[0]


def act(fwd=0.0, side=0.0, turn=0.0, neck=0.0, pan=0.0, tilt=0.0, mouth=0.0, kick=0.0):
    return np.array([fwd, side, turn, neck, pan, tilt, mouth, 0.3, 0.0, kick])


def run(p, a, n):
    s = None
    events = []
    for _ in range(n):
        s = p.step(a)
        events.extend(p.info()["events"])
    return s, events


def test_spaces_are_table_3_3():
    p = AiboSoccer()
    assert p.perception_space is AIBO_PERCEPTION and len(p.perception_space) == 24
    assert p.actuation_space is AIBO_ACTUATION and len(p.actuation_space) == 10
    s = p.reset(seed=0)
    assert s.shape == (24,) and AIBO_PERCEPTION.contains(s)
    # Bounds: blobs (x, y, size) in [-2, 1] × [-2, 1] × [0, 1]; motors at their joint limits.
    np.testing.assert_array_equal(AIBO_PERCEPTION.low[:18], [-2.0, -2.0, 0.0] * 6)
    np.testing.assert_array_equal(AIBO_PERCEPTION.high[:18], [1.0] * 18)
    np.testing.assert_array_equal(AIBO_PERCEPTION.low[18:], [d.low for d in MOTORS])
    np.testing.assert_array_equal(AIBO_PERCEPTION.high[18:], [d.high for d in MOTORS])
    np.testing.assert_allclose(AIBO_ACTUATION.high[:3], [0.3, 0.2, 1.5])
    np.testing.assert_array_equal(AIBO_ACTUATION.low[3:9], [d.low for d in MOTORS])
    assert (AIBO_ACTUATION.low[9], AIBO_ACTUATION.high[9]) == (-1.0, 1.0)


def test_ball_ahead_is_seen_and_behind_is_absent():
    p = AiboSoccer()
    s = p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=0.0))
    s, _ = run(p, act(), 10)
    x, y, size = s[blob_slice("orange")]
    assert abs(x) < 0.05 and -1 <= y <= 1 and size > 0
    p.reset(seed=0, start=Start(robot_x=0.5, ball_x=-0.5))
    s, _ = run(p, act(), 10)
    np.testing.assert_array_equal(s[blob_slice("orange")], ABSENT)


def test_field_of_view_left_right_and_pan():
    # Ball 1 m ahead and 0.4 m to the left: 21.8° off axis, inside the 28.45° half FOV.
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=0.0, ball_y=0.4))
    s, _ = run(p, act(), 10)
    assert s[blob_slice("orange")][0] < -0.5  # left of centre → negative X
    # 0.8 m to the left (38.7°) is outside ...
    p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=0.0, ball_y=0.8))
    s, _ = run(p, act(), 10)
    np.testing.assert_array_equal(s[blob_slice("orange")], ABSENT)
    # ... until the head pans left toward it (the camera rotates about the neck pivot).
    s, _ = run(p, act(pan=math.atan2(0.8, 1.0 - aibo.NECK_PIVOT[0])), 20)
    assert abs(s[blob_slice("orange")][0]) < 0.02


def test_ball_close_is_below_a_level_view_and_seen_looking_down():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=CHIN))
    s, _ = run(p, act(), 20)
    np.testing.assert_array_equal(s[blob_slice("orange")], ABSENT)
    s, _ = run(p, act(neck=-1.3), 20)
    x, y, size = s[blob_slice("orange")]
    assert abs(x) < 0.1 and -1 < y < 1 and size > 0.05  # big blob: the ball under the chin


def test_goal_and_beacons_visible_from_the_field():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, robot_heading=0.0, ball_x=-1.0))
    s, _ = run(p, act(), 5)
    assert s[blob_slice("yellow")][2] > 0
    assert abs(s[blob_slice("yellow")][0]) < 0.05
    p.reset(seed=0, start=Start(robot_x=2.0, robot_heading=math.pi, ball_x=2.5))
    s, _ = run(p, act(), 5)
    np.testing.assert_array_equal(s[blob_slice("yellow")], ABSENT)
    # Facing the own half, black (y = -2.2) is on the left and white (y = 2.2) on the right.
    assert s[blob_slice("white")][2] > 0 and s[blob_slice("black")][2] > 0
    assert s[blob_slice("black")][0] < 0 < s[blob_slice("white")][0]
    # From the own half facing the goal end, blue is to the left of green.
    p.reset(seed=0, start=Start(robot_x=-2.5, robot_heading=0.0, ball_x=-1.0))
    s, _ = run(p, act(), 5)
    assert s[blob_slice("blue")][2] > 0 and s[blob_slice("green")][2] > 0
    assert s[blob_slice("blue")][0] < s[blob_slice("green")][0]


def test_nearer_ball_occludes_farther_goal_partly_and_robot_occludes_fully():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=-2.0))
    free, _ = run(p, act(), 5)
    # A ball between camera and goal covers part of the goal's blob.
    p.reset(seed=0, start=Start(robot_x=1.0, ball_x=2.6))
    near, _ = run(p, act(), 2)
    p.reset(seed=0, start=Start(robot_x=1.0, ball_x=-2.0))
    clear, _ = run(p, act(), 2)
    assert near[blob_slice("orange")][2] > 0
    assert 0 < near[blob_slice("yellow")][2] < clear[blob_slice("yellow")][2]
    # A second robot standing in front of the goal hides it completely.
    st = Start(robot_x=1.0, ball_x=-2.0, other_x=2.0, other_y=0.0, other_heading=math.pi / 2)
    p.reset(seed=0, start=st)
    hidden, _ = run(p, act(), 2)
    assert free[blob_slice("yellow")][2] > 0
    np.testing.assert_array_equal(hidden[blob_slice("yellow")], ABSENT)


def test_motor_limits_and_rate():
    p = AiboSoccer()
    p.reset(seed=0)
    lo = np.array([d.low for d in MOTORS])
    hi = np.array([d.high for d in MOTORS])
    a = act()
    a[3:9] = hi + 1.0  # out of range: clipped
    s = p.step(a)
    step1 = s[18:24] - aibo.MOTOR_REST
    assert np.all(np.abs(step1) <= aibo.MOTOR_RATE / 30 + 1e-12)
    s, _ = run(p, a, 60)
    np.testing.assert_allclose(s[18:24], hi)
    a[3:9] = lo - 1.0
    s, _ = run(p, a, 60)
    np.testing.assert_allclose(s[18:24], lo)


def test_walk_limits_speed_and_acceleration():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=-2.5, ball_x=2.0, ball_y=1.5))
    p.step(act(fwd=5.0))  # clipped to 0.3 m/s, reached at 1 m/s² in 0.3 s
    v1 = p.true_state()["robot"]["vx"]
    assert 0 < v1 <= aibo.WALK_ACCEL[0] / 30 + 1e-6
    run(p, act(fwd=5.0), 60)
    v = p.true_state()["robot"]["vx"]
    assert v == pytest.approx(0.3, abs=0.02)
    p.reset(seed=0, start=Start(robot_x=-2.5, ball_x=2.0, ball_y=1.5))
    run(p, act(turn=9.0), 60)
    assert p.true_state()["robot"]["w"] == pytest.approx(1.5, abs=0.05)


def test_bad_action_rejected_without_change():
    p = AiboSoccer()
    p.reset(seed=0)
    before = p.snapshot()
    with pytest.raises(SpaceError):
        p.step(np.zeros(9))
    with pytest.raises(SpaceError):
        p.step(np.full(10, np.nan))
    assert p.snapshot() == before


def _kick_from(ball_x, ball_y=0.0, neck=-1.3):
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, robot_y=0.0, ball_x=ball_x, ball_y=ball_y))
    _, events = run(p, act(neck=neck, kick=1.0), 1)
    _, ev2 = run(p, act(neck=neck), aibo.KICK_TICKS + 5)
    return p, events + ev2


def test_kick_moves_the_ball_only_from_under_the_chin():
    p, events = _kick_from(CHIN)
    assert "kick" in events and "kick_hit" in events
    assert p.true_state()["ball"]["vx"] > 1.5
    for bx, by in ((CHIN + 0.3, 0.0), (CHIN, 0.2), (-CHIN - 0.05, 0.0)):
        p, events = _kick_from(bx, by)
        assert "kick" in events and "kick_hit" not in events
        b = p.true_state()["ball"]
        assert (b["x"], b["y"]) == pytest.approx((bx, by), abs=1e-6)


def test_kick_from_mid_range_facing_goal_scores():
    p = AiboSoccer()
    x0 = GOAL_LINE_X - 2.5
    p.reset(seed=0, start=Start(robot_x=x0, ball_x=x0 + CHIN))
    run(p, act(neck=-1.3, kick=1.0), 1)
    _, events = run(p, act(neck=-1.3), 120)
    assert "goal" in events
    assert p.info()["score"] == 1 and p.info()["ball_in_goal"]


def test_trap_holds_the_ball_while_turning_and_mouth_reports_it():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=CHIN + 0.02))
    s, events = run(p, act(neck=-1.3, mouth=-0.9), 20)
    assert "trap" not in events  # mouth open: no trap yet
    s, events = run(p, act(neck=-1.3, mouth=0.0), 20)
    assert "trap" in events and p.info()["ball_held"]
    assert s[21] == pytest.approx(aibo.MOUTH_BALL_STOP)  # the ball stops the chin
    s, events = run(p, act(turn=1.5, neck=-1.3), 60)  # ~2 rad of turning
    ts = p.true_state()
    assert ts["robot"]["heading"] > 1.5
    assert ts["robot"]["ball_in_chin_zone"] and p.info()["ball_held"]
    # Kicking straight out of a full-speed turn still strikes the trapped ball.
    ticks = []
    for k in range(aibo.KICK_TICKS):
        p.step(act(turn=1.5, neck=-1.3, kick=1.0 if k == 0 else 0.0))
        ticks.append(p.info()["events"])
    # The ball stays pinned through the wind-up and is released by the strike itself.
    assert [e for e in ticks if "release" in e] == [["release", "kick_hit"]]
    assert ticks.index(["release", "kick_hit"]) == aibo.KICK_STRIKE_TICK
    assert not p.info()["ball_held"]
    assert math.hypot(p.true_state()["ball"]["vx"], p.true_state()["ball"]["vy"]) > 1.5
    # A head lowered onto the ball with the mouth shut all along does not trap it.
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=CHIN + 0.02))
    s, events = run(p, act(neck=-1.3, mouth=0.0), 40)
    assert "trap" not in events and not p.info()["ball_held"]
    assert s[21] == pytest.approx(aibo.MOUTH_BALL_STOP)  # but the ball still stops the chin
    # Without the trap pose the same turn leaves the ball behind.
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=CHIN + 0.02))
    run(p, act(neck=0.0), 20)
    run(p, act(turn=1.5, neck=0.0), 60)
    assert not p.true_state()["robot"]["ball_in_chin_zone"]


def test_block_widens_the_body():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=0.1, ball_y=0.25, robot_heading=0.0))
    _, events = run(p, act(kick=-1.0), 5)
    assert "block" in events and p.true_state()["robot"]["blocking"]
    # The bar (0.6 m wide) pushed the ball sitting beside the chest out of the way.
    assert p.true_state()["ball"]["y"] > 0.25 + 0.01 or p.true_state()["ball"]["x"] > 0.1 + 0.01
    run(p, act(), aibo.BLOCK_TICKS)
    assert not p.true_state()["robot"]["blocking"]


def test_ball_rolling_into_a_blocking_goalie_is_stopped():
    def trial(block):
        st = Start(
            robot_x=GOAL_LINE_X - 0.3,
            robot_y=0.25,
            robot_heading=math.pi,
            ball_x=1.8,
            ball_y=0.0,
            ball_vx=2.0,
            ball_vy=0.0,
        )
        p = AiboSoccer()
        p.reset(seed=0, start=st)
        _, events = run(p, act(kick=-1.0 if block else 0.0), 1)
        _, ev = run(p, act(), 90)
        return "goal" in events + ev

    assert trial(block=False)
    assert not trial(block=True)


def test_perception_noise_and_placement_noise_are_seeded():
    cfg = AiboConfig(perception_noise=0.05, placement_noise=0.1, heading_noise=0.1)
    a, b = AiboSoccer(cfg), AiboSoccer(cfg)
    sa = a.reset(seed=7, start=Start(robot_x=-1.0))
    sb = b.reset(seed=7, start=Start(robot_x=-1.0))
    np.testing.assert_array_equal(sa, sb)
    assert a.true_state()["robot"]["x"] != -1.0
    sc = b.reset(seed=8, start=Start(robot_x=-1.0))
    assert not np.array_equal(sa, sc)
    with pytest.raises(ValueError):
        AiboConfig(perception_noise=-1.0)


def test_second_robot_takes_its_own_action():
    st = Start(
        robot_x=-1.0,
        ball_x=0.0,
        other_x=2.5,
        other_y=0.0,
        other_heading=math.pi,
        other_role="goalie",
    )
    p = AiboSoccer()
    p.reset(seed=0, start=st)
    p.set_other_action(act(fwd=0.3))
    run(p, act(), 30)
    o = p.true_state()["other"]
    assert o["x"] < 2.5 - 0.1 and p.info()["other_role"] == "goalie"
    assert AIBO_PERCEPTION.contains(p.other_perception())
    with pytest.raises(SpaceError):
        p.set_other_action(np.zeros(3))
    q = AiboSoccer()
    q.reset(seed=0)
    with pytest.raises(RuntimeError):
        q.set_other_action(act())


def test_ball_does_not_stay_stuck_in_a_corner():
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=2.85, ball_y=1.85))
    _, events = run(p, act(), aibo.STUCK_TICKS + 2)
    assert "ball_stuck" in events
    b = p.true_state()["ball"]
    assert abs(b["x"]) < 2.85 - 0.1 and abs(b["y"]) < 1.85 - 0.1


def test_invalid_start_rejected():
    p = AiboSoccer()
    with pytest.raises(ValueError):
        p.reset(start=Start(robot_x=10.0))
    with pytest.raises(TypeError):
        p.reset(start="centre")
    with pytest.raises(ValueError):
        p.reset(start={"robot_x": 0.0, "nonsense": 1})
    assert BALL_RADIUS > 0


def test_respawn_after_goal_puts_the_ball_back():
    x0 = GOAL_LINE_X - 1.0
    st = Start(robot_x=x0, ball_x=x0 + CHIN)
    p = AiboSoccer(respawn_after_goal=1.0)
    p.reset(seed=0, start=st)
    run(p, act(neck=-1.3, kick=1.0), 1)
    _, events = run(p, act(neck=-1.3), 90)
    assert events.count("goal") == 1 and "respawn" in events
    b = p.true_state()["ball"]
    assert (b["x"], b["y"]) == pytest.approx((st.ball_x, st.ball_y), abs=0.05)
    assert p.info()["score"] == 1 and not p.info()["ball_in_goal"]


def test_other_perception_does_not_change_the_run():
    st = Start(robot_x=-1.0, other_x=1.0, other_y=0.0, other_heading=math.pi)
    cfg = AiboConfig(perception_noise=0.05, miss_rate=0.1)
    a, b = AiboSoccer(cfg), AiboSoccer(cfg)
    a.reset(seed=3, start=st)
    b.reset(seed=3, start=st)
    for _ in range(20):
        seen = a.other_perception()
        sa, sb = a.step(act(fwd=0.2)), b.step(act(fwd=0.2))
        np.testing.assert_array_equal(sa, sb)
    assert seen[blob_slice("orange")][2] > 0  # the other robot faces the ball


def test_snapshot_while_trapped_turning_and_blocking_replays_exactly():
    import json

    p = AiboSoccer(AiboConfig(perception_noise=0.02, walk_noise=0.1))
    p.reset(seed=5, start=Start(robot_x=0.0, ball_x=CHIN + 0.02))
    run(p, act(neck=-1.3, mouth=-0.9), 20)
    run(p, act(neck=-1.3, mouth=0.0), 20)
    run(p, act(turn=1.0, neck=-1.3), 10)
    assert p.info()["ball_held"]
    script = (
        [act(turn=1.2, fwd=0.1, neck=-1.3)] * 20
        + [act(neck=-1.3, kick=1.0)]
        + [act()] * 20
        + [act(kick=-1.0)]
        + [act(fwd=0.3)] * 40
    )
    for cut in (0, 5, 25, 45):
        q = AiboSoccer(p.config)
        q.restore(json.loads(json.dumps(p.snapshot())))
        ref = p.copy()
        for a in script[:cut]:
            q.step(a)
            ref.step(a)
        r = AiboSoccer(p.config)
        r.restore(json.loads(json.dumps(q.snapshot())))
        for a in script[cut:]:
            np.testing.assert_array_equal(r.step(a), ref.step(a))
        assert r.true_state() == ref.true_state()


@pytest.mark.parametrize("command, motion", [(1.0, "kick"), (-1.0, "block")])
def test_a_held_motion_command_restarts_exactly_when_the_motion_ends(command, motion):
    # motion_for / MOTION_TICKS are what the study uses to tell which ticks a motion
    # swallowed; they must agree with the robot: a command held on every tick starts the
    # motion again on the first tick after the previous one ended, never earlier.
    assert aibo.motion_for(command) == motion
    assert aibo.motion_for(0.5) is None and aibo.motion_for(-0.5) is None
    assert aibo.motion_for(0.0) is None
    n = aibo.MOTION_TICKS[motion]
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=0.0, ball_x=1.0))
    _, events = run(p, act(kick=command), 3 * n)
    assert events.count(motion) == 3
    _, events = run(p, act(kick=command), 1)
    assert events == [motion]
