"""The one platform interface every simulated robot implements.

Modelled on Gymnasium's contract but trimmed to what Dogged Learning needs (thesis §3.3): a
perception space, an actuation space, ``reset`` and ``step`` at a fixed tick, and a JSON-able
snapshot so a tick can be logged, replayed and re-rendered.
"""

from __future__ import annotations

import copy as _copy
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from backend.sim.spaces import Space

TICK_HZ = 30
DT = 1.0 / TICK_HZ


class Platform(ABC):
    """A robot (real or simulated) seen through its perception and actuation spaces.

    Subclasses set ``name``, ``perception_space`` and ``actuation_space`` and implement the
    abstract methods. ``np_random`` (seeded in :meth:`reset`) is the only source of randomness,
    so a seed fixes a whole run.
    """

    name: str
    version: str = "1"
    perception_space: Space
    actuation_space: Space
    dt: float = DT

    def __init__(self) -> None:
        self.np_random = np.random.default_rng()
        self.tick = 0

    @abstractmethod
    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        """Start a new trial; ``start`` selects a start configuration (platform-specific,
        e.g. a field-test location index). Returns the first perception."""

    @abstractmethod
    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply one actuation vector (physical units, clipped to the space) for one tick
        and return the next perception."""

    @abstractmethod
    def snapshot(self) -> dict[str, Any]:
        """The full simulator state as JSON-able data (including the RNG state)."""

    @abstractmethod
    def restore(self, state: dict[str, Any]) -> None:
        """Return to a state produced by :meth:`snapshot`; the following steps are then
        identical to those after the snapshot was taken."""

    def info(self) -> dict[str, Any]:
        """Game context for the client: events of the last tick, score, etc."""
        return {"tick": self.tick}

    def default_action(self, perception: np.ndarray) -> np.ndarray:
        """The platform's default controller (thesis §3.3.2), which acts when neither the
        demonstrator nor the learner is confident enough: by default it carries no task
        knowledge and, like the thesis, stops and awaits instruction (all-zero actuation
        in physical units, clipped into the space for dimensions whose range excludes 0).
        A platform that knows better overrides it."""
        return self.actuation_space.clip(np.zeros(len(self.actuation_space)))

    def copy(self) -> Platform:
        return _copy.deepcopy(self)
