"""The demonstrator interface shared by every hand-coded controller (thesis ch. 5).

A controller is a function of the AIBO's perception only (thesis §3.2.1: the demonstrator sees
what the robot sees, never the true world state), plus — where the thesis' controller is a
finite state machine — an explicit, inspectable FSM state. Reactive controllers (UGS, BT, HT,
...) have no state at all, which is what makes their data learnable by unimap regression.

Also here: :class:`Percept`, a named read-only view of a 24-D perception vector, and
:func:`command`, which assembles a 10-D physical actuation vector clipped to the space.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from backend.sim.aibo_spaces import (
    AIBO_ACTUATION,
    AIBO_PERCEPTION,
    COLOURS,
    MOTOR_OFFSET,
)
from backend.sim.spaces import all_finite

# The controllers know their own camera's field of view, as a programmer of the real robot
# would; nothing else about the simulator.
CAMERA_HFOV = math.radians(56.9)
CAMERA_VFOV = math.radians(45.2)

KICK = 1.0
BLOCK = -1.0
NO_KICK = 0.0


class Blob(NamedTuple):
    """One colour's blob: image X (left -1 … right 1), image Y (bottom -1 … top 1), size."""

    x: float
    y: float
    size: float

    @property
    def visible(self) -> bool:
        # ABSENT has size 0; any seen blob covers at least one pixel.
        return self.size > 0.0


_BLOB_INDEX = {c: 3 * i for i, c in enumerate(COLOURS)}
_BALL = _BLOB_INDEX["orange"]
_GOAL = _BLOB_INDEX["yellow"]
_SHAPE = AIBO_PERCEPTION.shape
_LOW = AIBO_ACTUATION.low.tolist()
_HIGH = AIBO_ACTUATION.high.tolist()


class Percept:
    """Named view of a 24-D AIBO perception vector (thesis Table 3.3).

    Parameters
    ----------
    perception
        The platform's perception vector; must have shape (24,) and be finite.

    Raises
    ------
    ValueError
        If the vector has the wrong shape or contains NaN/inf.
    """

    __slots__ = ("_v", "vector")

    def __init__(self, perception: np.ndarray) -> None:
        v = np.asarray(perception, dtype=float)
        if v.shape != _SHAPE:
            raise ValueError(f"perception must have shape {_SHAPE}, got {v.shape}")
        values = v.tolist()  # the controllers' arithmetic runs on Python floats
        if not all_finite(values):
            raise ValueError("perception contains NaN or inf")
        self.vector = v
        self._v = values

    def blob(self, colour: str) -> Blob:
        i = _BLOB_INDEX[colour]
        v = self._v
        return Blob(v[i], v[i + 1], v[i + 2])

    @property
    def ball(self) -> Blob:
        v = self._v
        return Blob(v[_BALL], v[_BALL + 1], v[_BALL + 2])

    @property
    def goal(self) -> Blob:
        v = self._v
        return Blob(v[_GOAL], v[_GOAL + 1], v[_GOAL + 2])

    def motor(self, i: int) -> float:
        return self._v[MOTOR_OFFSET + i]

    @property
    def neck_tilt(self) -> float:
        return self._v[MOTOR_OFFSET]

    @property
    def head_pan(self) -> float:
        return self._v[MOTOR_OFFSET + 1]

    @property
    def head_tilt(self) -> float:
        return self._v[MOTOR_OFFSET + 2]

    @property
    def mouth(self) -> float:
        return self._v[MOTOR_OFFSET + 3]

    @property
    def tail_tilt(self) -> float:
        return self._v[MOTOR_OFFSET + 4]

    @property
    def tail_pan(self) -> float:
        return self._v[MOTOR_OFFSET + 5]

    def bearing(self, blob: Blob) -> float:
        """Direction of a seen blob from the body's heading (radians, left +)."""
        return self.head_pan - blob.x * 0.5 * CAMERA_HFOV

    def elevation(self, blob: Blob) -> float:
        """Pitch of the line of sight to a seen blob (radians, up +)."""
        return self.neck_tilt + self.head_tilt + blob.y * 0.5 * CAMERA_VFOV


@dataclass(frozen=True, slots=True)
class HeadPose:
    """Targets of the four head motors (radians): neck tilt, head pan, head tilt, mouth."""

    neck_tilt: float
    head_pan: float
    head_tilt: float
    mouth: float


@dataclass(frozen=True, slots=True)
class TailPose:
    """Targets of the two tail motors (radians)."""

    tail_tilt: float = 0.0
    tail_pan: float = 0.0


def command(
    head: HeadPose,
    *,
    forward: float = 0.0,
    sideways: float = 0.0,
    turn: float = 0.0,
    tail: TailPose | None = None,
    kick: float = NO_KICK,
) -> np.ndarray:
    """A 10-D physical actuation vector, every entry clipped to the actuation space.

    Walk velocities are in m/s and rad/s (forward +, left +, counter-clockwise +); ``kick``
    is ``KICK`` (1), ``BLOCK`` (-1) or ``NO_KICK`` (0).
    """
    tail_tilt, tail_pan = (0.0, 0.0) if tail is None else (tail.tail_tilt, tail.tail_pan)
    # Actuation order (backend.sim.aibo_spaces): walk 3, motor targets 6, kick.
    a = (
        forward,
        sideways,
        turn,
        head.neck_tilt,
        head.head_pan,
        head.head_tilt,
        head.mouth,
        tail_tilt,
        tail_pan,
        kick,
    )
    # ``backend.sim.spaces.clip_float`` of each value, written out (a call per value costs
    # more than the comparisons); NaN stays NaN, for the platform to reject.
    return np.array(
        [
            (x if x < hi else hi) if x > lo else (x if x != x else lo)
            for x, lo, hi in zip(a, _LOW, _HIGH, strict=True)
        ],
        dtype=float,
    )


class Controller(ABC):
    """A hand-coded demonstrator: perception in, 10-D physical actuation out.

    Subclasses set ``name`` (a short id such as ``"ugs"``) and, if they are finite state
    machines, ``states`` — the FSM's state names, first one initial. ``state`` is then the
    current state's name and ``state_index`` its position (the explicit state dimension of
    AQ+, thesis §5.2.4); reactive controllers have ``states == ()``, ``state is None`` and
    ``state_index == 0``.

    :meth:`act` validates its input before touching any state, so a bad perception raises
    ``ValueError`` and leaves the controller as it was.
    """

    name: ClassVar[str]
    states: ClassVar[tuple[str, ...]] = ()

    def __init__(self) -> None:
        self.state: str | None = self.states[0] if self.states else None

    def reset(self) -> None:
        """Forget everything about the previous trial (back to the initial FSM state)."""
        self.state = self.states[0] if self.states else None

    @property
    def state_index(self) -> int:
        return self.states.index(self.state) if self.state is not None else 0

    def act(self, perception: np.ndarray) -> np.ndarray:
        """The actuation (10-D, physical units) for one tick's perception (24-D)."""
        return self.decide(Percept(perception))

    @abstractmethod
    def decide(self, p: Percept) -> np.ndarray:
        """The controller's policy on a validated perception."""
