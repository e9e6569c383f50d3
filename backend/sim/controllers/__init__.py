"""Hand-coded controllers (demonstrators) of thesis ch. 5, by name.

``make_controller("ugs")`` etc. builds a fresh controller; :data:`CONTROLLERS` maps each
name to its class. Scorers: ``ugs`` (Algorithm 5.1), ``mgs`` (Figure 5.4; ``mgs_hold``
holds the kick while the motion plays); ``goalie``
(§5.4); subtasks ``ba``, ``tr``, ``aq``, ``aq+``, ``ht``, ``bt``, ``gc`` (§5.2.4); and the
field test's ``shooter``.
"""

from __future__ import annotations

from backend.sim.controllers.base import Controller, Percept, command
from backend.sim.controllers.goalie import Goalie
from backend.sim.controllers.mgs import HoldingMultimapGoalScorer, MultimapGoalScorer
from backend.sim.controllers.shooter import Shooter
from backend.sim.controllers.subtasks import (
    Acquire,
    AcquirePlus,
    BallApproach,
    BallTrack,
    GoalCharge,
    HeadTail,
    Trap,
)
from backend.sim.controllers.ugs import UnimapGoalScorer

CONTROLLERS: dict[str, type[Controller]] = {
    c.name: c
    for c in (
        UnimapGoalScorer,
        MultimapGoalScorer,
        HoldingMultimapGoalScorer,
        Goalie,
        BallApproach,
        Trap,
        Acquire,
        AcquirePlus,
        HeadTail,
        BallTrack,
        GoalCharge,
        Shooter,
    )
}


def make_controller(name: str) -> Controller:
    """A fresh controller called ``name``; ``ValueError`` lists the known names."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}") from None


__all__ = ["CONTROLLERS", "Controller", "Percept", "command", "make_controller"]
