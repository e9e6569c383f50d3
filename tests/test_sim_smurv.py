import math

import numpy as np

from backend.sim.field import Start
from backend.sim.smurv import SMURV_ABSENT, SMURV_ACTUATION, SMURV_PERCEPTION, SmurvSoccer


def box(s, i):
    return s[4 * i : 4 * i + 4]


def test_spaces_are_table_3_3():
    assert len(SMURV_PERCEPTION) == 26 and len(SMURV_ACTUATION) == 2
    assert SMURV_PERCEPTION.names[-2:] == ("bumper_left", "bumper_right")
    np.testing.assert_array_equal(SMURV_PERCEPTION.low, [-2.0] * 24 + [0.0, 0.0])
    np.testing.assert_array_equal(SMURV_PERCEPTION.high, [1.0] * 26)
    np.testing.assert_array_equal(SMURV_ACTUATION.low, [-0.5, -2.0])
    np.testing.assert_array_equal(SMURV_ACTUATION.high, [0.5, 2.0])


def test_ball_box_seen_ahead_and_absent_behind():
    p = SmurvSoccer()
    s = p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=0.0))
    b = box(s, 1)
    assert -1 <= b[0] < b[2] <= 1 and -1 <= b[1] < b[3] <= 1 and abs(b[0] + b[2]) < 0.02
    s = p.reset(seed=0, start=Start(robot_x=-1.0, robot_heading=math.pi, ball_x=0.0))
    np.testing.assert_array_equal(box(s, 1), SMURV_ABSENT)


def test_bumpers_report_the_side_of_contact():
    p = SmurvSoccer()
    # Drive at the left wall turned 45° left of it: the left bumper touches first.
    p.reset(seed=0, start=Start(robot_x=0.0, robot_y=1.6, robot_heading=math.pi / 4, ball_x=-2.0))
    seen = np.zeros(2)
    for _ in range(60):
        s = p.step(np.array([0.5, 0.0]))
        seen = np.maximum(seen, s[-2:])
    assert seen[0] == 1.0 and seen[1] == 0.0
    p.reset(
        seed=0, start=Start(robot_x=0.0, robot_y=1.6, robot_heading=math.pi * 3 / 4, ball_x=-2.0)
    )
    seen = np.zeros(2)
    for _ in range(60):
        s = p.step(np.array([0.5, 0.0]))
        seen = np.maximum(seen, s[-2:])
    assert seen[0] == 0.0 and seen[1] == 1.0
    # Away from everything nothing is pressed.
    p.reset(seed=0, start=Start(robot_x=0.0, robot_y=0.0, ball_x=-2.0))
    s = p.step(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(s[-2:], [0.0, 0.0])


def test_cannot_drive_sideways_and_pushes_the_ball():
    p = SmurvSoccer()
    p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=-0.6))
    for _ in range(90):
        p.step(np.array([0.5, 0.0]))
    t = p.true_state()
    assert abs(t["robot"]["y"]) < 1e-6 and t["ball"]["x"] > -0.3
