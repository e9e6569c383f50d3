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
from backend.sim.controllers.subtasks import MOUTH_OPEN
from backend.sim.spaces import clip_float


class UnimapGoalScorer(Controller):
    """Algorithm 5.1: spin → circle → sidestep → approach → kick; reactive.

    Examples
    --------
    >>> from backend.sim.aibo_spaces import ABSENT
    >>> p = np.zeros(24); p[0:18] = ABSENT * 6
    >>> bool(UnimapGoalScorer().act(p)[2] > 0)  # nothing in view: spin
    True
    """

    name: ClassVar[str] = "ugs"

    # Lower neck fully forward-down, upper tilt up: the camera looks 15° down from low on
    # the chest, so the goal stays in view at every distance and the ball until it is in
    # the kick zone. The mouth is kept open so the chin never traps the ball.
    head: ClassVar[HeadPose] = HeadPose(math.radians(-60), 0.0, math.radians(45), MOUTH_OPEN)
    spin_speed: ClassVar[float] = 1.0  # rad/s, counter-clockwise while nothing is seen
    # Lined up: ball centred and goal straight behind it (image X units).
    lineup_tol: ClassVar[float] = 0.1
    centre_tol: ClassVar[float] = 0.2
    # Kickable: ball low in the image (within ~0.3 m of the body centre) and centred.
    kick_y: ClassVar[float] = -0.45
    kick_size: ClassVar[float] = 0.01
    kick_centre: ClassVar[float] = 0.25
    # Circling keeps the ball at this image height (about 0.55 m away) while stepping right.
    circle_y: ClassVar[float] = 0.1
    turn_gain: ClassVar[float] = 1.6
    approach_speed: ClassVar[float] = 0.22
    sidestep_gain: ClassVar[float] = 0.5
    circle_sideways: ClassVar[float] = -0.16
    distance_gain: ClassVar[float] = 0.8

    def decide(self, p: Percept) -> np.ndarray:
        ball, goal = p.ball, p.goal
        if ball.visible and goal.visible:
            err = goal.x - ball.x
            lined_up = abs(err) < self.lineup_tol and abs(ball.x) < self.centre_tol
            kickable = (
                ball.y < self.kick_y
                and ball.size > self.kick_size
                and abs(ball.x) < self.kick_centre
            )
            if lined_up and kickable:
                return command(self.head, kick=KICK)
            # Approach when lined up, sidestep when not: stepping sideways towards the goal's
            # side moves the near ball over the far goal in the image (parallax) while the
            # turn keeps the ball centred. The two blend over one tolerance width, so that
            # near-identical perceptions get near-identical actions, the property unimap
            # regression relies on (§5.1).
            w = clip_float(2.0 - abs(err) / self.lineup_tol, 0.0, 1.0)
            forward = w * self.approach_speed + (1 - w) * self._hold_distance(ball.y)
            return command(
                self.head,
                forward=forward,
                sideways=clip_float(self.sidestep_gain * err, -0.2, 0.2),
                turn=-self.turn_gain * ball.x,
            )
        if ball.visible:
            # Circle to the right around the ball at roughly constant distance.
            return command(
                self.head,
                forward=self._hold_distance(ball.y),
                sideways=self.circle_sideways,
                turn=-self.turn_gain * ball.x,
            )
        return command(self.head, turn=self.spin_speed)

    def _hold_distance(self, y: float) -> float:
        # Image height grows with distance for a camera looking down at the floor.
        return clip_float(self.distance_gain * (y - self.circle_y), -0.12, 0.22)
