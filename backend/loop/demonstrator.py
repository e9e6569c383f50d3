"""The one demonstrator interface of the loop and its adapters (thesis §3.2).

A demonstrator answers ``action(perception, frame)`` with a :class:`Demonstration` (the
action in physical units plus the frame id of the perception it answers) or ``None`` when it
gives no input this tick (ς_D = 0). The adapters:

* :class:`HumanDemonstrator` — a person at a browser or a bot, fed from outside with
  :meth:`~HumanDemonstrator.submit`. Asynchronous: it returns the latest action it was given,
  with the (possibly older) frame that action answered, so reaction lag can be logged.
  Mixed initiative: in ``hold`` mode that action is applied every tick; in ``release`` mode
  the user watches and nothing is returned.
* :class:`ControllerDemonstrator` — a hand-coded controller (HCC) that always demonstrates;
  synchronous, so the frame answered is the current one.
* :class:`HumanGatedController` (HGC, §3.2.2) — an HCC the user switches on and off; the user
  controls the presence of instruction, not its content.
* :class:`HelpedHuman` — a person who may switch the HGC on: it demonstrates while on,
  the person's held action otherwise;
* :class:`NullDemonstrator` — never demonstrates (pure autonomy / evaluation).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from backend.protocol import ControlMode
from backend.sim.spaces import Space


@dataclass(frozen=True, slots=True)
class Demonstration:
    """A demonstrated action (physical units) and the frame id of the perception it answers."""

    action: np.ndarray
    frame: int


@runtime_checkable
class Controller(Protocol):
    """What the adapters need of a hand-coded controller (``backend.sim.controllers``)."""

    def reset(self) -> None: ...

    def act(self, perception: np.ndarray) -> np.ndarray: ...


class Demonstrator(ABC):
    """Source of demonstrated actions for the loop."""

    kind: ClassVar[str]

    def reset(self) -> None:  # noqa: B027 - most demonstrators have nothing to reset
        """Start of a new episode (platform reset)."""

    @abstractmethod
    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        """The demonstrated action for the perception of ``frame``, or None for no input."""


class NullDemonstrator(Demonstrator):
    """Never demonstrates: the learner or the default controller always acts."""

    kind = "none"

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        return None


class ControllerDemonstrator(Demonstrator):
    """A hand-coded controller as an always-present demonstrator.

    Parameters
    ----------
    controller
        Object with ``reset()`` and ``act(perception) -> action`` (physical units).
    """

    kind = "hcc"

    def __init__(self, controller: Controller) -> None:
        self.controller = controller

    def reset(self) -> None:
        self.controller.reset()

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        a = self.controller.act(perception)
        return Demonstration(np.asarray(a, dtype=float), frame)


class HumanGatedController(Demonstrator):
    """HGC (§3.2.2): a hand-coded controller the user switches on and off.

    While off it returns nothing and does not run, so its state would be stale; switching
    it on therefore resets it, and it starts its task afresh from the current perception.

    Parameters
    ----------
    controller
        Object with ``reset()`` and ``act(perception) -> action``.
    enabled
        Initial switch state (off: the user turns instruction on).
    """

    kind = "hgc"

    def __init__(self, controller: Controller, enabled: bool = False) -> None:
        self.controller = controller
        self.enabled = bool(enabled)

    def set_enabled(self, on: bool) -> None:
        """Switch the controller on (``True``) or off; switching on resets it."""
        on = bool(on)
        if on and not self.enabled:
            self.controller.reset()
        self.enabled = on

    def toggle(self) -> bool:
        """Flip the switch; returns the new state."""
        self.set_enabled(not self.enabled)
        return self.enabled

    def reset(self) -> None:
        self.controller.reset()

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        if not self.enabled:
            return None
        return Demonstration(np.asarray(self.controller.act(perception), dtype=float), frame)


class HelpedHuman(Demonstrator):
    """A person with the Human-Gated Controller at hand (the ``hgc`` session demonstrator):
    while the person has the HGC switched on it demonstrates; otherwise the person's own
    held action does, as in a plain ``human`` session. So a player who never touches the
    switch still teaches by playing, and one who switches it on hands the robot to the
    hand-coded controller without letting go of the session.
    """

    kind = "hgc"

    def __init__(self, human: HumanDemonstrator, hgc: HumanGatedController) -> None:
        self.human = human
        self.hgc = hgc

    def reset(self) -> None:
        self.hgc.reset()
        self.human.reset()

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        if self.hgc.enabled:
            return self.hgc.action(perception, frame)
        return self.human.action(perception, frame)


class HumanDemonstrator(Demonstrator):
    """A remote human (or bot): the latest action received and the frame it answered.

    Parameters
    ----------
    space
        The platform's actuation space; submitted actions are checked against it (shape,
        finiteness and bounds) before anything changes.
    max_age
        If set, an action older than this many frames is no longer applied (the user's
        input has gone silent, e.g. a stalled connection). None: hold it indefinitely.

    Examples
    --------
    >>> from backend.sim.spaces import Dim, Space
    >>> h = HumanDemonstrator(Space([Dim("v", -1, 1)]))
    >>> h.submit(np.array([0.5]), frame=3)
    True
    >>> d = h.action(np.zeros(1), frame=5)
    >>> float(d.action[0]), d.frame
    (0.5, 3)
    >>> _ = h.submit(None, frame=5, mode=ControlMode.RELEASE)
    >>> h.action(np.zeros(1), frame=6) is None
    True
    """

    kind = "human"

    def __init__(self, space: Space, max_age: int | None = None) -> None:
        if max_age is not None and max_age < 0:
            raise ValueError("max_age must be >= 0 or None")
        self.space = space
        self.max_age = max_age
        self.mode = ControlMode.RELEASE
        self._latest: Demonstration | None = None
        self._frame = -1  # newest frame any accepted message answered

    @property
    def latest(self) -> Demonstration | None:
        return self._latest

    def submit(
        self, action: np.ndarray | None, frame: int, mode: ControlMode = ControlMode.HOLD
    ) -> bool:
        """Take in one message from the user.

        Parameters
        ----------
        action
            The commanded action (physical units) or None for "no input".
        frame
            Frame id of the perception the user was looking at.
        mode
            ``hold`` (demonstrate) or ``release`` (watch).

        Returns
        -------
        bool
            False if the message answered an older frame than one already accepted (it
            arrived out of order) and was ignored; True if it was taken in.

        Raises
        ------
        backend.sim.spaces.SpaceError
            If ``action`` has the wrong shape, is not finite or is out of bounds; ValueError
            for a negative frame. Nothing changes in either case.
        """
        if int(frame) != frame or frame < 0:
            raise ValueError(f"frame must be a non-negative integer, got {frame!r}")
        mode = ControlMode(mode)
        a = None if action is None else self.space.check(action, bounds=True).copy()
        if frame < self._frame:
            return False
        self._frame = int(frame)
        self.mode = mode
        self._latest = None if a is None else Demonstration(a, int(frame))
        return True

    def release(self) -> None:
        """Give control back (the user released it, or the connection dropped)."""
        self.mode = ControlMode.RELEASE

    def reset(self) -> None:
        # A new episode: an action aimed at the old trial must not carry over.
        self._latest = None

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        d = self._latest
        if self.mode is not ControlMode.HOLD or d is None:
            return None
        if self.max_age is not None and frame - d.frame > self.max_age:
            return None
        return d
