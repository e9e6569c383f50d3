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
from typing import ClassVar

import numpy as np

from backend.sim.aibo_spaces import (
    AIBO_ACTUATION,
    AIBO_PERCEPTION,
    KICK_INDEX,
    MOTOR_OFFSET,
    MOTOR_TARGET_OFFSET,
    blob_slice,
)

# The controllers know their own camera's field of view, as a programmer of the real robot
# would; nothing else about the simulator.
CAMERA_HFOV = math.radians(56.9)
CAMERA_VFOV = math.radians(45.2)

KICK = 1.0
BLOCK = -1.0
NO_KICK = 0.0


@dataclass(frozen=True, slots=True)
class Blob:
    """One colour's blob: image X (left -1 … right 1), image Y (bottom -1 … top 1), size."""

    x: float
    y: float
    size: float

    @property
    def visible(self) -> bool:
        # ABSENT has size 0; any seen blob covers at least one pixel.
        return self.size > 0.0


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

    __slots__ = ("vector",)

    def __init__(self, perception: np.ndarray) -> None:
        v = np.asarray(perception, dtype=float)
        if v.shape != AIBO_PERCEPTION.shape:
            raise ValueError(f"perception must have shape {AIBO_PERCEPTION.shape}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("perception contains NaN or inf")
        self.vector = v

    def blob(self, colour: str) -> Blob:
        x, y, s = self.vector[blob_slice(colour)]
        return Blob(float(x), float(y), float(s))

    @property
    def ball(self) -> Blob:
        return self.blob("orange")

    @property
    def goal(self) -> Blob:
        return self.blob("yellow")

    def motor(self, i: int) -> float:
        return float(self.vector[MOTOR_OFFSET + i])

    @property
    def neck_tilt(self) -> float:
        return self.motor(0)

    @property
    def head_pan(self) -> float:
        return self.motor(1)

    @property
    def head_tilt(self) -> float:
        return self.motor(2)

    @property
    def mouth(self) -> float:
        return self.motor(3)

    @property
    def tail_tilt(self) -> float:
        return self.motor(4)

    @property
    def tail_pan(self) -> float:
        return self.motor(5)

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
    tail = tail or TailPose()
    a = np.empty(len(AIBO_ACTUATION))
    a[0:3] = forward, sideways, turn
    a[MOTOR_TARGET_OFFSET : MOTOR_TARGET_OFFSET + 6] = (
        head.neck_tilt,
        head.head_pan,
        head.head_tilt,
        head.mouth,
        tail.tail_tilt,
        tail.tail_pan,
    )
    a[KICK_INDEX] = kick
    return np.clip(a, AIBO_ACTUATION.low, AIBO_ACTUATION.high)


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
