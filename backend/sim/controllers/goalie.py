"""Goalie, thesis §5.4 and Figure 5.2c.

Stands in the goal; sweeps its head side to side until it sees the ball, then locks on to it
(head tracking) and turns its body towards it without leaving the goal. When the ball comes
close (blob larger than ``block_size``) it plays the block motion; when it is very close and
in front (under the chin) it kicks it away instead.

Its explicit FSM state is ``sweep_left``, ``sweep_right`` or ``track``: the sweep direction
is the only thing it remembers (when it loses the ball it sweeps towards the side the head
last pointed to). The thesis notes the same ambiguity for its human-demonstrated goalie: with
no ball in view the demonstrator sometimes swept left and sometimes right (§5.4.1).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import BLOCK, KICK, Controller, HeadPose, Percept, command
from backend.sim.controllers.subtasks import MOUTH_SHUT, track_head
from backend.sim.spaces import clip_float


class Goalie(Controller):
    """Sweep → track (turn towards the ball) → block when close / kick when very close."""

    name: ClassVar[str] = "goalie"
    states: ClassVar[tuple[str, ...]] = ("sweep_left", "sweep_right", "track")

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

    def decide(self, p: Percept) -> np.ndarray:
        ball = p.ball
        if not ball.visible:
            if self.state == "track":
                self.state = "sweep_left" if p.head_pan >= 0 else "sweep_right"
            if p.head_pan > self.sweep_limit - math.radians(5):
                self.state = "sweep_right"
            elif p.head_pan < -self.sweep_limit + math.radians(5):
                self.state = "sweep_left"
            left = self.state == "sweep_left"
            step = self.sweep_step if left else -self.sweep_step
            pan = clip_float(p.head_pan + step, -self.sweep_limit, self.sweep_limit)
            neck = self.sweep_neck_far if left else self.sweep_neck_near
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
