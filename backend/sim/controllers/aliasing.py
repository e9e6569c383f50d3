"""Counting perceptual aliasing in a demonstrator's data (thesis §5.2, Figure 5.10).

A policy is aliased where (nearly) the same perception was met with clearly different
actions. We measure it the way a unimap regressor would suffer it: scale perceptions and
actions to [-1, 1] (what the learners see) and count the points that have a neighbour within
``radius`` in perception whose action is more than ``action_gap`` away.

A reactive controller's data is a function of perception: such pairs occur only where its
policy is discontinuous (a decision boundary, the discrete kick), a set that shrinks with the
radius. A state machine's data also has them wherever one perception is met in two FSM
states — the multimap of thesis §5.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.spaces import Space


@dataclass(frozen=True, slots=True)
class AliasingReport:
    """Nearest-neighbour aliasing statistics of one data set."""

    n_points: int
    close_pairs: int  # points with at least one other point within ``radius``
    aliased_pairs: int  # points with a neighbour within ``radius`` acting ``action_gap`` apart
    radius: float
    action_gap: float
    cross_state: int = 0  # aliased points with a conflicting neighbour in another FSM state

    @property
    def aliased_fraction(self) -> float:
        """Share of all points that have an aliased neighbour."""
        return self.aliased_pairs / self.n_points if self.n_points else 0.0


def aliasing(
    perceptions: np.ndarray,
    actions: np.ndarray,
    *,
    radius: float = 0.05,
    action_gap: float = 1.0,
    states: np.ndarray | None = None,
    perception_space: Space = AIBO_PERCEPTION,
    actuation_space: Space = AIBO_ACTUATION,
) -> AliasingReport:
    """Count points with a near-identical perception elsewhere that was answered differently.

    Parameters
    ----------
    perceptions
        (n, 24) physical perceptions (or (n, d) of ``perception_space``).
    actions
        (n, 10) physical actions, row i answering perception i (or of ``actuation_space``).
    radius
        Euclidean distance in [-1, 1]-scaled perception below which two perceptions count as
        the same.
    action_gap
        Euclidean distance in [-1, 1]-scaled action above which two actions count as
        different.
    states
        Optional (n,) FSM state index per point (the demonstrator's hidden state); then
        ``cross_state`` counts the aliased points whose conflict comes from another state.
    perception_space, actuation_space
        The spaces that scale the data; e.g. AQ+'s perception with its state dimension.

    Examples
    --------
    >>> X = np.zeros((2, 24)); Y = np.zeros((2, 10)); Y[:, 2] = -1.5, 1.5  # one view, two turns
    >>> aliasing(X, Y).aliased_pairs
    2
    """
    X = np.asarray(perceptions, dtype=float)
    Y = np.asarray(actions, dtype=float)
    P, A = perception_space, actuation_space
    if X.ndim != 2 or X.shape[1] != len(P):
        raise ValueError(f"perceptions must be (n, {len(P)}), got {X.shape}")
    if Y.shape != (X.shape[0], len(A)):
        raise ValueError(f"actions must be ({X.shape[0]}, {len(A)}), got {Y.shape}")
    S = None if states is None else np.asarray(states)
    if S is not None and S.shape != (X.shape[0],):
        raise ValueError(f"states must be ({X.shape[0]},), got {S.shape}")
    if radius <= 0 or action_gap <= 0:
        raise ValueError("radius and action_gap must be positive")
    n = X.shape[0]
    if n < 2:
        return AliasingReport(n, 0, 0, radius, action_gap)
    Xu = P.to_unit(np.clip(X, P.low, P.high))
    Yu = A.to_unit(np.clip(Y, A.low, A.high))
    neighbours = cKDTree(Xu).query_ball_point(Xu, radius)
    close = aliased = cross = 0
    for i, js in enumerate(neighbours):
        others = np.asarray([j for j in js if j != i], dtype=int)
        if others.size == 0:
            continue
        close += 1
        conflict = others[np.linalg.norm(Yu[others] - Yu[i], axis=1) > action_gap]
        if conflict.size:
            aliased += 1
            cross += bool(S is not None and (S[conflict] != S[i]).any())
    return AliasingReport(n, close, aliased, radius, action_gap, cross)
