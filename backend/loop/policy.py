"""A learned policy: a learner plus the robot's spaces, usable wherever a controller is.

The learner was trained on perceptions and actions scaled to [-1, 1]
(:meth:`~backend.sim.spaces.Space.to_unit`), as :class:`~backend.loop.dogged.DoggedLoop` feeds
it. :class:`LearnedPolicy` does the same scaling on the way in, maps the learner's output back
with :meth:`~backend.sim.spaces.Space.from_unit`, clips it into the actuation space, and
reads the discrete kick dimension with the thresholds of :mod:`backend.sim.aibo_spaces`
(> 0.5 kick, < -0.5 block, otherwise nothing): a regressor's output is continuous, and an
average of "kick" and "walk" demonstrations (0.5 · 1 + 0.5 · 0 = 0.5) must not half-kick.

It has ``reset()`` / ``act(perception)``, so :func:`backend.sim.field_test.run_field_test`
evaluates it exactly as it evaluates a hand-coded controller.
"""

from __future__ import annotations

import numpy as np

from backend.learners.base import Learner
from backend.sim.aibo_spaces import (
    AIBO_ACTUATION,
    AIBO_PERCEPTION,
    BLOCK_THRESHOLD,
    KICK_INDEX,
    KICK_THRESHOLD,
)
from backend.sim.spaces import Kind, Space


def threshold_discrete(action: np.ndarray, space: Space) -> np.ndarray:
    """Snap the discrete dimensions of ``action`` (physical units) to -1, 0 or 1.

    Only the AIBO kick/block dimension is discrete; its thresholds are
    ``KICK_THRESHOLD`` and ``BLOCK_THRESHOLD``. Returns a new array.
    """
    out = np.array(action, dtype=float)
    for i, dim in enumerate(space.dims):
        if dim.kind is not Kind.DISCRETE:
            continue
        v = out[i]
        out[i] = 1.0 if v > KICK_THRESHOLD else (-1.0 if v < BLOCK_THRESHOLD else 0.0)
    return out


class LearnedPolicy:
    """A trained learner acting as a controller (``reset()`` / ``act(perception)``).

    Parameters
    ----------
    learner
        Any :class:`~backend.learners.base.Learner` with ``in_dim`` = perception dims and
        ``out_dim`` = actuation dims, trained on [-1, 1]-scaled pairs.
    perception, actuation
        The spaces (default: the AIBO's 24-D perception and 10-D actuation).
    name
        Label in field-test results (default: the learner's kind).

    Attributes
    ----------
    last_confidence : float
        The learner's confidence in the last action (0 before the first).
    predictions : int
        Number of ``act`` calls since construction (for cost accounting).
    """

    def __init__(
        self,
        learner: Learner,
        perception: Space = AIBO_PERCEPTION,
        actuation: Space = AIBO_ACTUATION,
        *,
        name: str | None = None,
    ) -> None:
        if (learner.in_dim, learner.out_dim) != (len(perception), len(actuation)):
            raise ValueError(
                f"learner is {learner.in_dim}->{learner.out_dim} but the spaces are "
                f"{len(perception)}->{len(actuation)}"
            )
        self.learner = learner
        self.perception = perception
        self.actuation = actuation
        self.name = name or learner.kind
        self.last_confidence = 0.0
        self.predictions = 0

    def reset(self) -> None:
        """Nothing to forget: the policy is a function of the perception (the learner is
        never updated here)."""
        self.last_confidence = 0.0

    def act(self, perception: np.ndarray) -> np.ndarray:
        """The physical 10-D action for a physical perception.

        Raises
        ------
        ValueError
            Wrong shape or a non-finite value (from the space's ``check``).
        """
        p = self.perception.check(perception)
        y, conf = self.learner.predict(self.perception.to_unit(p))
        y = np.asarray(y, dtype=float)
        self.predictions += 1
        if not np.all(np.isfinite(y)):
            # A broken prediction must not reach the motors: stand still instead.
            self.last_confidence = 0.0
            return self.actuation.clip(np.zeros(len(self.actuation)))
        self.last_confidence = float(conf)
        a = self.actuation.clip(self.actuation.from_unit(y))
        return threshold_discrete(a, self.actuation)


__all__ = ["KICK_INDEX", "LearnedPolicy", "threshold_discrete"]
