"""Counting perceptual aliasing in a demonstrator's data (thesis §5.2, Figure 5.10).

A policy is aliased where (nearly) the same perception was met with clearly different
actions. We measure it the way a unimap regressor would suffer it: scale perceptions and
actions to [-1, 1] (what the learners see), pair every point with its nearest neighbour in
perception, and count the pairs that lie within ``radius`` in perception yet more than
``action_gap`` apart in action.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION


@dataclass(frozen=True, slots=True)
class AliasingReport:
    """Nearest-neighbour aliasing statistics of one data set."""

    n_points: int
    close_pairs: int  # points whose nearest neighbour is within ``radius``
    aliased_pairs: int  # … and whose actions are more than ``action_gap`` apart
    radius: float
    action_gap: float

    @property
    def aliased_fraction(self) -> float:
        """Share of all points that have an aliased nearest neighbour."""
        return self.aliased_pairs / self.n_points if self.n_points else 0.0


def aliasing(
    perceptions: np.ndarray,
    actions: np.ndarray,
    *,
    radius: float = 0.05,
    action_gap: float = 0.5,
) -> AliasingReport:
    """Count nearest-neighbour pairs with near-identical perception and different action.

    Parameters
    ----------
    perceptions
        (n, 24) physical perceptions.
    actions
        (n, 10) physical actions, row i answering perception i.
    radius
        Euclidean distance in [-1, 1]-scaled perception below which two perceptions count as
        the same.
    action_gap
        Euclidean distance in [-1, 1]-scaled action above which two actions count as
        different.

    Exact duplicate perceptions are paired with each other (distance 0), so a controller
    that answers one perception two ways is caught even when it does so repeatedly.
    """
    X = np.asarray(perceptions, dtype=float)
    Y = np.asarray(actions, dtype=float)
    if X.ndim != 2 or X.shape[1] != len(AIBO_PERCEPTION):
        raise ValueError(f"perceptions must be (n, {len(AIBO_PERCEPTION)}), got {X.shape}")
    if Y.shape != (X.shape[0], len(AIBO_ACTUATION)):
        raise ValueError(f"actions must be ({X.shape[0]}, {len(AIBO_ACTUATION)}), got {Y.shape}")
    if radius <= 0 or action_gap <= 0:
        raise ValueError("radius and action_gap must be positive")
    n = X.shape[0]
    if n < 2:
        return AliasingReport(n, 0, 0, radius, action_gap)
    Xu = AIBO_PERCEPTION.to_unit(np.clip(X, AIBO_PERCEPTION.low, AIBO_PERCEPTION.high))
    Yu = AIBO_ACTUATION.to_unit(np.clip(Y, AIBO_ACTUATION.low, AIBO_ACTUATION.high))
    dist, idx = cKDTree(Xu).query(Xu, k=2)
    # Column 0 is the point itself unless it has an exact duplicate; take the other one.
    self_first = idx[:, 0] == np.arange(n)
    nn = np.where(self_first, idx[:, 1], idx[:, 0])
    d = np.where(self_first, dist[:, 1], dist[:, 0])
    close = d < radius
    gap = np.linalg.norm(Yu - Yu[nn], axis=1)
    aliased = close & (gap > action_gap)
    return AliasingReport(n, int(close.sum()), int(aliased.sum()), radius, action_gap)
