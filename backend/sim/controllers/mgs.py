"""Multimap goal scorer (MGS), thesis §5.2, Figures 5.2b and 5.4.

A finite state machine over four subtasks: seek (= BA: find the ball and walk straight to
it, ignoring the goal), trap (TR: scoop the ball under the chin; the whole motion runs before
anything else happens), aim (turn with the ball held until the goal is centred) and kick.
Holding the ball while aiming is what makes it better than the unimap scorer, which has to
walk round a free ball; the price is perceptual aliasing: the same perception (ball under the
chin, head down) is met in seek, trap and aim with different commanded actions, so the policy
is a multimap and unimap regression averages it into nonsense (§5.2, §5.3).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from backend.sim.controllers.base import KICK, NO_KICK, Controller, HeadPose, Percept, command
from backend.sim.controllers.subtasks import MOUTH_SHUT, BallApproach, Trap
from backend.sim.spaces import clip_float


class MultimapGoalScorer(Controller):
    """Figure 5.4: seek → trap → aim → kick → seek.

    Transitions: seek → trap when the ball is under the nose; trap → aim when the trap's
    mouth check finds the ball locked, trap → seek when it does not; aim → kick when the goal
    is centred in view, aim → seek if the ball slips out; kick → seek when the kick motion
    has played.

    It kicks on one tick and then sends "kick 0" while the kick motion plays; the robot
    ignores those commands (:mod:`backend.sim.aibo`). :class:`HoldingMultimapGoalScorer`
    holds the kick instead.
    """

    name: ClassVar[str] = "mgs"
    states: ClassVar[tuple[str, ...]] = ("seek", "trap", "aim", "kick")

    # While aiming the neck stays down (so the chin keeps the ball) and the upper tilt goes
    # up: the camera looks 5° down, over the held ball, at the goal.
    aim_head: ClassVar[HeadPose] = HeadPose(math.radians(-50), 0.0, math.radians(45), MOUTH_SHUT)
    aim_turn: ClassVar[float] = 0.8  # rad/s = 1.5° a tick: cannot skip over aim_tol
    aim_tol: ClassVar[float] = math.radians(4)
    kick_ticks: ClassVar[int] = 20
    max_aim_ticks: ClassVar[int] = 300
    hold_kick: ClassVar[bool] = False
    # The kick motion's length on the platform (backend.sim.aibo.KICK_TICKS, which a
    # controller may not import: it sees only the perception; the test checks the two agree).
    kick_motion_ticks: ClassVar[int] = 15

    def __init__(self) -> None:
        super().__init__()
        self.seek = BallApproach()
        self.trap = Trap()
        self._t = 0

    def reset(self) -> None:
        super().reset()
        self.seek.reset()
        self.trap.reset()
        self._t = 0

    def _enter(self, state: str) -> None:
        self.state, self._t = state, 0
        if state == "trap":
            self.trap.restart()

    def decide(self, p: Percept) -> np.ndarray:
        if self.state == "seek":
            if not self.seek.at_ball(p):
                return self.seek.decide(p)
            self._enter("trap")
        if self.state == "trap":
            out = self.trap.decide(p)
            if self.trap.done:
                self._enter("aim")
            elif self.trap.just_failed:
                self._enter("seek")
            return out
        self._t += 1
        if self.state == "aim":
            goal = p.goal
            if not self.trap.is_locked(p):
                # The mouth closed all the way: the ball slipped out. Fetch it again.
                self._enter("seek")
                return self.seek.decide(p)
            if goal.visible and abs(p.bearing(goal)) < self.aim_tol:
                self._enter("kick")
                return command(self.aim_head, kick=KICK)
            if self._t > self.max_aim_ticks:
                self._enter("seek")
                return self.seek.decide(p)
            # Turn towards the goal if it is in view, else keep turning one way.
            turn = self.aim_turn
            if goal.visible:
                turn = clip_float(2.0 * p.bearing(goal), -self.aim_turn, self.aim_turn)
            return command(self.aim_head, turn=turn)
        # kick: stand while the platform plays the kick motion, then fetch the ball again.
        if self._t >= self.kick_ticks:
            self._enter("seek")
            return self.seek.decide(p)
        # The motion plays on the kick tick and the kick_motion_ticks - 1 after it; a kick
        # held past that would start a second motion.
        hold = self.hold_kick and self._t < self.kick_motion_ticks
        return command(self.aim_head, kick=KICK if hold else NO_KICK)


class HoldingMultimapGoalScorer(MultimapGoalScorer):
    """The multimap scorer holding the kick while the kick motion plays (``mgs_hold``).

    As a person holds the button: "kick 1" on every tick of the motion instead of one
    "kick 1" and fourteen ignored "kick 0". The robot does exactly what it does under
    :class:`MultimapGoalScorer` (the motion ignores commands while it plays, and the hold
    ends with it), but each shot is now a segment of consistent "kick 1" ticks in the
    demonstrations, which a mixture of experts can isolate (docs/results.md).
    """

    name: ClassVar[str] = "mgs_hold"
    hold_kick: ClassVar[bool] = True
