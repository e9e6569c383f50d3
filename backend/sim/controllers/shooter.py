"""A scripted shooter: the second robot that takes the shots in goalie trials (thesis §5.4).

The thesis' shots were kicked by a person "from each location towards the center of the
goal, attempting to maintain constant velocity"; here a robot, started behind the ball and
facing the goal, walks straight through the ball keeping ball and goal lined up and kicks
once. After its one shot it stands still, so every goalie trial is one shot.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import KICK, Controller, HeadPose, Percept, command


class Shooter(Controller):
    """Approach the ball lined up with the goal, kick once, then stand still."""

    name: ClassVar[str] = "shooter"
    states: ClassVar[tuple[str, ...]] = ("approach", "shot")

    head: ClassVar[HeadPose] = HeadPose(math.radians(-25), 0.0, math.radians(5), 0.0)
    speed: ClassVar[float] = 0.2
    kick_y: ClassVar[float] = -0.55
    kick_size: ClassVar[float] = 0.06

    def decide(self, p: Percept) -> np.ndarray:
        ball, goal = p.ball, p.goal
        if self.state == "shot" or not ball.visible:
            return command(self.head)
        if ball.y < self.kick_y and ball.size > self.kick_size and abs(ball.x) < 0.2:
            self.state = "shot"
            return command(self.head, kick=KICK)
        sideways = 0.0
        if goal.visible:
            sideways = float(np.clip(0.5 * (goal.x - ball.x), -0.1, 0.1))
        return command(self.head, forward=self.speed, sideways=sideways, turn=-1.6 * ball.x)
