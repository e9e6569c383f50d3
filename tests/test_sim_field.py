import itertools
import json
import math

import numpy as np
import pytest

from backend.sim import field as fld
from backend.sim.world import Collision, World


def test_walls_form_a_closed_outline_with_a_goal_recess():
    segs = fld.wall_segments()
    for (_, b), (a, _) in zip(segs, segs[1:] + segs[:1], strict=True):
        assert a == pytest.approx(b)  # each segment starts where the previous ended
    xs = [p[0] for s in segs for p in s]
    assert max(xs) == pytest.approx(fld.GOAL_LINE_X + fld.GOAL_DEPTH)
    goal = [segs[i] for i in fld.GOAL_SEGMENTS]
    assert all(max(a[0], b[0]) > fld.GOAL_LINE_X for a, b in goal)


def test_in_goal_needs_the_whole_ball_over_the_line_between_the_posts():
    r = fld.BALL_RADIUS
    assert fld.in_goal(fld.GOAL_LINE_X + r + 0.01, 0.0)
    assert not fld.in_goal(fld.GOAL_LINE_X + r - 0.01, 0.0)
    assert not fld.in_goal(fld.GOAL_LINE_X + 0.2, fld.GOAL_HALF_WIDTH + 0.01)


def test_start_validation_and_round_trip(tmp_path):
    s = fld.Start(robot_x=1.0, other_x=2.0, other_y=0.0, other_heading=math.pi, other_role="goalie")
    assert s.has_other and fld.Start.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError):
        fld.Start(ball_x=3.5)
    with pytest.raises(ValueError):
        fld.Start(other_x=1.0)  # half a pose
    with pytest.raises(ValueError):
        fld.Start(other_x=1.0, other_y=0.0, other_heading=0.0, other_role="referee")
    with pytest.raises(ValueError):
        fld.Start(robot_x=float("nan"))
    p = tmp_path / "starts.json"
    p.write_text(json.dumps({"locations": [{"index": 1, "name": "a", **s.to_dict()}]}))
    assert fld.load_start_locations(p) == [s]


def test_world_ball_bounces_off_walls_and_slows_down():
    w = World()
    w.ball.position = (2.5, 0.0 + 1.0)
    w.ball.velocity = (2.0, 0.0)
    touched = False
    for _ in range(60):
        w.step()
        touched |= w.ball_wall_contact
    assert touched and w.ball.velocity.x < 0  # came back off the end wall
    assert abs(w.ball.position.x) < fld.HALF_LENGTH
    speeds = []
    for _ in range(30):
        w.step()
        speeds.append(w.ball.velocity.length)
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))
    assert len({Collision.WALL, Collision.BALL, Collision.ROBOT, Collision.BLOCK}) == 4


def test_world_state_round_trip_steps_identically():
    import pymunk

    def make():
        w = World()
        w.add_robot(lambda b: [pymunk.Circle(b, 0.1)], 1.0, 1.0, 5.0, 1.0)
        return w

    a = make()
    a.robots[0].chassis.position = (0.0, 0.0)
    a.ball.position = (0.3, 0.02)
    a.robots[0].command = (0.3, 0.0, 0.2)
    for _ in range(30):
        a.step()
    b = make()
    b.set_state(json.loads(json.dumps(a.state())))
    for _ in range(60):
        a.step()
        b.step()
    np.testing.assert_array_equal(a.state()["ball"], b.state()["ball"])
    assert a.state() == b.state()
