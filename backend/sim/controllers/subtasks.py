"""The goal-scoring subtasks and related skills of thesis §5.2, Table 5.2, as controllers.

BA (ball approach), TR (trap), AQ (acquire = BA then TR, an FSM), AQ+ (AQ with its FSM state
as an explicit extra perception/actuation dimension, §5.2.4), HT (head mirrors tail), BT
(ball track) and GC (goal charge). BA, BT, HT and GC are reactive; TR, AQ and AQ+ are state
machines, and the multimap goal scorer (:mod:`backend.sim.controllers.mgs`) is built from BA
and TR.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, HEAD_MOTORS, TAIL_MOTORS
from backend.sim.controllers.base import (
    CAMERA_HFOV,
    CAMERA_VFOV,
    Controller,
    HeadPose,
    Percept,
    TailPose,
    command,
)
from backend.sim.spaces import Dim, Kind, Space, clip_float

NECK_MIN, NECK_MAX = HEAD_MOTORS[0].low, HEAD_MOTORS[0].high
PAN_MIN, PAN_MAX = HEAD_MOTORS[1].low, HEAD_MOTORS[1].high
TILT_MIN, TILT_MAX = HEAD_MOTORS[2].low, HEAD_MOTORS[2].high
MOUTH_OPEN, MOUTH_SHUT = HEAD_MOTORS[3].low, HEAD_MOTORS[3].high

LOOK_AHEAD = HeadPose(math.radians(-10), 0.0, 0.0, MOUTH_SHUT)


def track_head(p: Percept, gain: float = 0.6, mouth: float = MOUTH_SHUT) -> HeadPose:
    """Head targets that move the ball towards the image centre (visual servoing, BT).

    Pan corrects image X; the lower neck corrects image Y, the upper tilt stays level. With
    no ball in view the head holds where it is.
    """
    ball = p.ball
    if not ball.visible:
        return HeadPose(p.neck_tilt, p.head_pan, p.head_tilt, mouth)
    pan = p.head_pan - gain * ball.x * 0.5 * CAMERA_HFOV
    neck = p.neck_tilt + gain * ball.y * 0.5 * CAMERA_VFOV
    return HeadPose(
        clip_float(neck, NECK_MIN, NECK_MAX),
        clip_float(pan, PAN_MIN, PAN_MAX),
        0.0,
        mouth,
    )


class BallTrack(Controller):
    """BT: move only the head to keep the orange ball centred in view; no walking."""

    name: ClassVar[str] = "bt"

    def decide(self, p: Percept) -> np.ndarray:
        return command(track_head(p), tail=TailPose(p.tail_tilt, p.tail_pan))


class HeadTail(Controller):
    """HT: using only the motor sensors, move the head to mirror the tail.

    Head pan follows tail pan and the lower neck follows tail tilt (both scaled range to
    range). In the thesis a person moved the tail by hand; here the controller itself wags the
    tail slowly (an open-loop clock, the one piece of hidden state, which plays the person),
    so the head has something to mirror.
    """

    name: ClassVar[str] = "ht"
    wag_period: ClassVar[int] = 150  # ticks per tail sweep cycle (5 s at 30 Hz)

    def __init__(self) -> None:
        super().__init__()
        self._t = 0

    def reset(self) -> None:
        super().reset()
        self._t = 0

    def decide(self, p: Percept) -> np.ndarray:
        pan_u = _to_unit(p.tail_pan, TAIL_MOTORS[1])
        tilt_u = _to_unit(p.tail_tilt, TAIL_MOTORS[0])
        head = HeadPose(
            _from_unit(tilt_u, HEAD_MOTORS[0]),
            _from_unit(pan_u, HEAD_MOTORS[1]),
            0.0,
            MOUTH_SHUT,
        )
        phase = 2 * math.pi * self._t / self.wag_period
        self._t += 1
        tail = TailPose(
            _from_unit(math.sin(0.5 * phase), TAIL_MOTORS[0]),
            _from_unit(math.sin(phase), TAIL_MOTORS[1]),
        )
        return command(head, tail=tail)


def _to_unit(v: float, d: Dim) -> float:
    return clip_float((2 * v - d.high - d.low) / (d.high - d.low), -1.0, 1.0)


def _from_unit(u: float, d: Dim) -> float:
    return 0.5 * (d.high + d.low) + 0.5 * u * (d.high - d.low)


class GoalCharge(Controller):
    """GC: rotate in place to find the goal, walk at it, stop when it fills the view."""

    name: ClassVar[str] = "gc"
    head: ClassVar[HeadPose] = LOOK_AHEAD
    stop_size: ClassVar[float] = 0.35
    speed: ClassVar[float] = 0.22
    spin_speed: ClassVar[float] = 1.0

    def decide(self, p: Percept) -> np.ndarray:
        goal = p.goal
        if not goal.visible:
            return command(self.head, turn=self.spin_speed)
        turn = 1.5 * p.bearing(goal)
        if goal.size >= self.stop_size:
            return command(self.head, turn=0.5 * turn)
        return command(self.head, forward=self.speed * (1.0 - abs(goal.x)), turn=turn)


class BallApproach(Controller):
    """BA (the MGS's "seek"): spin until the ball is seen, walk to it while lowering the head
    to keep it in view, stop when it is directly under the nose.
    """

    name: ClassVar[str] = "ba"
    spin_speed: ClassVar[float] = 1.0
    speed: ClassVar[float] = 0.24
    turn_gain: ClassVar[float] = 2.0
    # "Under the nose": line of sight to the ball steeper than this, ball near centre.
    stop_elevation: ClassVar[float] = math.radians(-45)
    slow_elevation: ClassVar[float] = math.radians(-25)
    stop_bearing: ClassVar[float] = math.radians(10)

    def decide(self, p: Percept) -> np.ndarray:
        ball = p.ball
        if not ball.visible:
            return command(LOOK_AHEAD, turn=self.spin_speed)
        # Mouth open while approaching: a lowered head with a shut mouth would trap the ball
        # by accident, and the trap is a separate subtask.
        head = track_head(p, mouth=MOUTH_OPEN)
        bearing = p.bearing(ball)
        if self.at_ball(p):
            return command(head)
        elev = p.elevation(ball)
        # Slow down as the line of sight steepens (ball close) and when it is off to a side.
        closeness = clip_float(
            (elev - self.stop_elevation) / (self.slow_elevation - self.stop_elevation), 0.25, 1.0
        )
        forward = self.speed * closeness * max(0.0, math.cos(bearing)) ** 4
        return command(head, forward=forward, turn=self.turn_gain * bearing)

    def at_ball(self, p: Percept) -> bool:
        """True when the ball is directly under the nose: the transition into the trap."""
        ball = p.ball
        return (
            ball.visible
            and p.elevation(ball) < self.stop_elevation
            and abs(p.bearing(ball)) < self.stop_bearing
        )


@dataclass(frozen=True, slots=True)
class Keyframe:
    """One step of an open-loop motion: hold ``head`` (walking ``forward``) for ``ticks``."""

    ticks: int
    head: HeadPose
    forward: float = 0.0


class Trap(Controller):
    """TR: lift the head fully, reach the chin out and scoop the ball back under it; then
    feel with the mouth whether the ball is locked. Locked: stop. Not: trap again.

    An open-loop keyframe motion (thesis Figure 5.7a) followed by a check; the FSM state is
    the motion's phase, and a tick counter within it.
    """

    name: ClassVar[str] = "tr"
    states: ClassVar[tuple[str, ...]] = ("lift", "scoop", "check", "locked")
    lift: ClassVar[Keyframe] = Keyframe(6, HeadPose(NECK_MAX, 0.0, TILT_MAX, MOUTH_OPEN))
    scoop: ClassVar[Keyframe] = Keyframe(
        10, HeadPose(math.radians(-60), 0.0, 0.0, MOUTH_OPEN), forward=0.08
    )
    check: ClassVar[Keyframe] = Keyframe(8, HeadPose(math.radians(-60), 0.0, 0.0, MOUTH_SHUT))
    hold: ClassVar[HeadPose] = HeadPose(math.radians(-60), 0.0, 0.0, MOUTH_SHUT)
    # A ball under the chin stops the mouth closing: it stays this far open.
    locked_mouth: ClassVar[float] = math.radians(-12)

    def __init__(self) -> None:
        super().__init__()
        self._t = 0
        self.just_failed = False

    def reset(self) -> None:
        super().reset()
        self._t = 0
        self.just_failed = False

    @property
    def done(self) -> bool:
        return self.state == "locked"

    def restart(self) -> None:
        """Start the motion from its first keyframe."""
        self.state, self._t, self.just_failed = "lift", 0, False

    def decide(self, p: Percept) -> np.ndarray:
        if self.state == "locked":
            return command(self.hold)
        self.just_failed = False
        frame = {"lift": self.lift, "scoop": self.scoop, "check": self.check}[self.state]
        out = command(frame.head, forward=frame.forward)
        self._t += 1
        if self._t >= frame.ticks:
            self._t = 0
            if self.state == "lift":
                self.state = "scoop"
            elif self.state == "scoop":
                self.state = "check"
            else:
                locked = self.is_locked(p)
                self.state = "locked" if locked else "lift"
                self.just_failed = not locked
        return out

    def is_locked(self, p: Percept) -> bool:
        """The mouth, told to shut, is held open by the ball."""
        return p.mouth < self.locked_mouth


class Acquire(Controller):
    """AQ: ball approach, and when stopped at the ball, the trap (thesis Figure 5.5c).

    An FSM over the BA and TR subtasks. Its perception is aliased: on the last BA tick and
    the first TR tick the robot sees the same thing (ball under the nose, head down, walk
    zero) but commands the head down in one and up in the other (thesis Figure 5.10).
    """

    name: ClassVar[str] = "aq"
    states: ClassVar[tuple[str, ...]] = ("seek", "trap", "hold")

    def __init__(self) -> None:
        super().__init__()
        self.approach = BallApproach()
        self.trap = Trap()

    def reset(self) -> None:
        super().reset()
        self.approach.reset()
        self.trap.reset()

    def decide(self, p: Percept) -> np.ndarray:
        if self.state == "seek" and self.approach.at_ball(p):
            self.state = "trap"
            self.trap.restart()
        if self.state == "seek":
            return self.approach.decide(p)
        out = self.trap.decide(p)
        if self.trap.state == "locked":
            self.state = "hold"
        elif self.trap.just_failed:
            # The check failed and the trap restarted: go back to the ball first.
            self.state = "seek"
        return out


AQ_PLUS_PERCEPTION = Space(
    [*AIBO_PERCEPTION.dims, Dim("subtask", 0, 2, kind=Kind.DISCRETE, doc="0 seek, 1 trap, 2 hold")]
)
AQ_PLUS_ACTUATION = Space(
    [*AIBO_ACTUATION.dims, Dim("subtask", 0, 2, kind=Kind.DISCRETE, doc="0 seek, 1 trap, 2 hold")]
)


class AcquirePlus(Acquire):
    """AQ+: AQ with its FSM state as an explicit discrete dimension (thesis §5.2.4).

    The platform's perception and actuation are each extended by one dimension holding
    :attr:`state_index` (0 seek, 1 trap, 2 hold; spaces ``AQ_PLUS_PERCEPTION`` and
    ``AQ_PLUS_ACTUATION``): :meth:`augment` appends the state the
    controller is in to a perception, :meth:`augment_action` appends the state it moved to
    to its action. With it, the seek/trap aliasing of AQ disappears: inputs on the two sides
    of a transition differ in the state dimension.
    """

    name: ClassVar[str] = "aq+"

    def augment(self, perception: np.ndarray) -> np.ndarray:
        """Perception (24-D) → 25-D with the current state index appended."""
        return np.append(Percept(perception).vector, float(self.state_index))

    def augment_action(self, action: np.ndarray) -> np.ndarray:
        """Action (10-D) → 11-D with the state index after the last :meth:`act` appended."""
        return np.append(np.asarray(action, dtype=float), float(self.state_index))
