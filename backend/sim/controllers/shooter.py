"""A scripted shooter: the second robot that takes the shots in goalie trials (thesis §5.4).

The thesis' shots were kicked by a person "from each location towards the center of the
goal, attempting to maintain constant velocity". Here a robot, started behind the ball and
facing the goal, dribbles the ball towards the goal (walking through it, keeping ball and
goal lined up) until the goal looks big enough — about 2.4 m away, so every shot reaches the
goal at a similar speed — and then kicks once. After its one shot it stands still, so every
goalie trial is exactly one shot.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import KICK, Controller, HeadPose, Percept, command
from backend.sim.controllers.subtasks import MOUTH_OPEN
from backend.sim.controllers.ugs import UnimapGoalScorer
from backend.sim.spaces import clip_float


class Shooter(Controller):
    """Find the ball, dribble it lined up with the goal into range, kick once, stand still.

    States: ``approach`` (find the ball, walk at it; with the goal out of view circle the
    ball as the unimap scorer does), ``push`` (the ball has been seen low in the image, so
    when it drops out of view it is against the chest) and ``shot``.
    """

    name: ClassVar[str] = "shooter"
    states: ClassVar[tuple[str, ...]] = ("approach", "push", "shot")

    # The unimap scorer's head pose: goal and ball both in view down to the kick zone.
    head: ClassVar[HeadPose] = HeadPose(math.radians(-60), 0.0, math.radians(45), MOUTH_OPEN)
    speed: ClassVar[float] = 0.2
    kick_y: ClassVar[float] = -0.45
    kick_size: ClassVar[float] = 0.01
    range_size: ClassVar[float] = 0.06  # goal blob size at ~2.4 m: close enough to shoot
    lineup_tol: ClassVar[float] = 0.08

    def __init__(self) -> None:
        super().__init__()
        self._circle = UnimapGoalScorer()

    def decide(self, p: Percept) -> np.ndarray:
        ball, goal = p.ball, p.goal
        if self.state == "shot":
            return command(self.head)
        in_range = goal.visible and goal.size > self.range_size
        if ball.visible and goal.visible:
            low = ball.y < self.kick_y and ball.size > self.kick_size and abs(ball.x) < 0.25
            if low:
                self.state = "push"
            if low and in_range and abs(goal.x - ball.x) < self.lineup_tol:
                self.state = "shot"
                return command(self.head, kick=KICK)
            # Walk through the ball, stepping sideways to keep the goal behind it (dribble).
            sideways = clip_float(0.5 * (goal.x - ball.x), -0.1, 0.1)
            return command(self.head, forward=self.speed, sideways=sideways, turn=-1.6 * ball.x)
        if ball.visible:
            # Goal out of view: circle the ball like the unimap scorer until it shows.
            return self._circle.decide(p)
        if self.state == "push" and goal.visible:
            # The ball was last seen low: it is against the chest, below the image. Shoot if
            # in range, else keep pushing it towards the goal.
            if in_range and abs(goal.x) < self.lineup_tol:
                self.state = "shot"
                return command(self.head, kick=KICK)
            return command(self.head, forward=0.12, turn=-0.5 * goal.x)
        # Lost: back off while turning, which also brings a ball under the chest into view.
        self.state = "approach"
        return command(self.head, forward=-0.08, turn=0.8)
