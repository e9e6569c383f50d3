"""Unimap goal scorer (UGS), thesis Algorithm 5.1 and Figure 5.2a.

Nested if/else on the current ball and goal blobs, with no internal state: spin until the
ball is seen, circle the ball (to the right, keeping it centred) until the goal is in view
behind it, sidestep until ball and goal line up, approach, kick. The head is held still in one
pose, so the head-angle perceptions never vary and the action is a function of the two blobs
alone — the property that lets unimap regression (SOGP) learn it (§5.1).

Its known weaknesses are the thesis' own: it circles one way only, so from the left of the
field it must go all the way round the ball, and near the walls it cannot get behind the ball
to line it up with the goal.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import KICK, Controller, HeadPose, Percept, command


class UnimapGoalScorer(Controller):
    """Algorithm 5.1: spin → circle → sidestep → approach → kick; reactive.

    Examples
    --------
    >>> from backend.sim.aibo_spaces import ABSENT
    >>> p = np.zeros(24); p[0:18] = ABSENT * 6
    >>> UnimapGoalScorer().act(p)[2] > 0  # nothing in view: spin
    True
    """

    name: ClassVar[str] = "ugs"

    # Head held slightly down so the ball stays in view up to kicking range while a goal
    # across the field still shows near the top of the image.
    head: ClassVar[HeadPose] = HeadPose(math.radians(-25), 0.0, math.radians(5), 0.0)
    spin_speed: ClassVar[float] = 1.0  # rad/s, counter-clockwise while nothing is seen
    # Lined up: ball centred and goal straight behind it (image X units).
    lineup_tol: ClassVar[float] = 0.12
    centre_tol: ClassVar[float] = 0.25
    # Kickable: ball low in the image and large, i.e. under the chin.
    kick_y: ClassVar[float] = -0.55
    kick_size: ClassVar[float] = 0.06
    kick_centre: ClassVar[float] = 0.2
    # Circling keeps this blob size (the ball's distance) while stepping right.
    circle_size: ClassVar[float] = 0.02
    turn_gain: ClassVar[float] = 1.6
    approach_speed: ClassVar[float] = 0.22
    sidestep_gain: ClassVar[float] = 0.5
    circle_sideways: ClassVar[float] = -0.16
    circle_forward_gain: ClassVar[float] = 3.0

    def decide(self, p: Percept) -> np.ndarray:
        ball, goal = p.ball, p.goal
        lined_up = (
            ball.visible
            and goal.visible
            and abs(goal.x - ball.x) < self.lineup_tol
            and abs(ball.x) < self.centre_tol
        )
        if lined_up:
            if (
                ball.y < self.kick_y
                and ball.size > self.kick_size
                and abs(ball.x) < self.kick_centre
            ):
                return command(self.head, kick=KICK)
            # Approach: walk at the ball, steering to keep it (and so the goal) centred.
            return command(self.head, forward=self.approach_speed, turn=-self.turn_gain * ball.x)
        if ball.visible and goal.visible:
            # Sidestep: step towards the side that moves the ball over the goal in the image
            # (parallax: the near ball shifts more than the far goal), keeping the ball centred.
            return command(
                self.head,
                forward=self._hold_distance(ball.size) * 0.5,
                sideways=float(np.clip(self.sidestep_gain * (goal.x - ball.x), -0.2, 0.2)),
                turn=-self.turn_gain * ball.x,
            )
        if ball.visible:
            # Circle to the right around the ball at roughly constant distance.
            return command(
                self.head,
                forward=self._hold_distance(ball.size),
                sideways=self.circle_sideways,
                turn=-self.turn_gain * ball.x,
            )
        return command(self.head, turn=self.spin_speed)

    def _hold_distance(self, size: float) -> float:
        # Blob size falls with distance squared; compare square roots so the gain is even.
        err = math.sqrt(self.circle_size) - math.sqrt(max(size, 0.0))
        return float(np.clip(self.circle_forward_gain * err, -0.15, 0.25))
