"""Goalie, thesis §5.4 and Figure 5.2c.

Stands in the goal; sweeps its head side to side until it sees the ball, then locks on to it
(head tracking) and turns its body towards it without leaving the goal. When the ball comes
close (blob larger than ``block_size``) it plays the block motion; when it is very close and
in front (under the chin) it kicks it away instead.

The sweep direction is the controller's one piece of state (``states`` ``sweep``/``track``
plus the direction). The thesis notes the same ambiguity for its human-demonstrated goalie:
with no ball in view the demonstrator sometimes swept left and sometimes right (§5.4.1).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import BLOCK, KICK, Controller, HeadPose, Percept, command
from backend.sim.controllers.subtasks import MOUTH_SHUT, track_head


class Goalie(Controller):
    """Sweep → track (turn towards the ball) → block when close / kick when very close."""

    name: ClassVar[str] = "goalie"
    states: ClassVar[tuple[str, ...]] = ("sweep", "track")

    # Sweeping left the head looks far (shots on their way), sweeping right it looks down
    # at the goal mouth (a ball resting at the goalie's feet).
    sweep_neck_far: ClassVar[float] = math.radians(-12)
    sweep_neck_near: ClassVar[float] = math.radians(-45)
    sweep_limit: ClassVar[float] = math.radians(80)
    sweep_step: ClassVar[float] = math.radians(9)  # per-tick target lead over the head
    turn_gain: ClassVar[float] = 1.8
    block_size: ClassVar[float] = 0.03
    clear_size: ClassVar[float] = 0.08
    clear_elevation: ClassVar[float] = math.radians(-34)  # about 0.3 m: in kicking reach

    def __init__(self) -> None:
        super().__init__()
        self.direction = 1.0  # +1 sweeps left, -1 right

    def reset(self) -> None:
        super().reset()
        self.direction = 1.0

    def decide(self, p: Percept) -> np.ndarray:
        ball = p.ball
        if not ball.visible:
            self.state = "sweep"
            if p.head_pan > self.sweep_limit - math.radians(5):
                self.direction = -1.0
            elif p.head_pan < -self.sweep_limit + math.radians(5):
                self.direction = 1.0
            pan = float(
                np.clip(
                    p.head_pan + self.direction * self.sweep_step,
                    -self.sweep_limit,
                    self.sweep_limit,
                )
            )
            neck = self.sweep_neck_far if self.direction > 0 else self.sweep_neck_near
            return command(HeadPose(neck, pan, 0.0, MOUTH_SHUT))
        self.state = "track"
        head = track_head(p)
        bearing = p.bearing(ball)
        turn = self.turn_gain * bearing
        if (
            ball.size > self.clear_size
            and p.elevation(ball) < self.clear_elevation
            and abs(bearing) < math.radians(10)
        ):
            return command(head, turn=turn, kick=KICK)
        if ball.size > self.block_size:
            return command(head, turn=turn, kick=BLOCK)
        return command(head, turn=turn)
