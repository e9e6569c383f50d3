"""The crowd policy's learner: which one, with what settings, and training it.

Outside studies a scope trains the crowd trainer's configured learner (settings
``crowd_learner_kind`` / ``crowd_learner_params``) over the per-task defaults below, the
settings the crowd protocol of the soccer study was run with (``research/hyperparams.py``:
SOGP with a kernel width of 0.2 on the unit-scaled 24-D perception; at most 3000 training
points on the unimap scorer, 4000 on the multimap one, 2000 on the goalie). They are the
learner's own bounded ``Config`` (``backend/learners/bounds.py``) and pass the live limits
(:func:`~backend.learners.registry.live_config`), so a new session can start from any
crowd version.

Pure: no database, no asyncio.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import learner_class, live_config


@dataclass(frozen=True)
class LearnerSpec:
    """The learner a scope trains: kind, hyper-parameters, training-set cap."""

    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    max_points: int = 3000


TASK_DEFAULTS: dict[str | None, tuple[dict[str, Any], int]] = {
    "ugs": ({"w": 0.2}, 3000),
    "mgs": ({"w": 0.2}, 4000),
    "goalie": ({"w": 0.2}, 2000),
    None: ({}, 2000),  # the virtual platform
}
"""Per task: SOGP settings and the training-set cap (``research.hyperparams``)."""


def task_learner(
    task: str | None, kind: str = "sogp", params: dict[str, Any] | None = None, max_points=None
) -> LearnerSpec:
    """The learner of a task scope: ``kind`` with the task's defaults (SOGP's only: other
    kinds start from their own) overridden by ``params``; ``ValueError`` if the result is
    outside the live bounds."""
    defaults, cap = TASK_DEFAULTS.get(task, TASK_DEFAULTS[None])
    merged = {**(defaults if kind == "sogp" else {}), **(params or {})}
    live_config(kind, merged)
    return LearnerSpec(kind, merged, int(max_points or cap))


def make_learner(spec: LearnerSpec, d_in: int, d_out: int, seed: int) -> Learner:
    """A fresh learner of ``spec``."""
    klass = learner_class(spec.kind)
    return klass(d_in, d_out, klass.Config(**spec.params), seed)


def train(learner: Learner, X: np.ndarray, Y: np.ndarray) -> float:
    """Update ``learner`` on the unit-scaled pairs in order, then run its consolidation
    step if it has one (the temporal ROGER's split moves); returns the seconds it took."""
    t0 = time.perf_counter()
    if len(X):
        learner.update_many(np.asarray(X, dtype=float), np.asarray(Y, dtype=float))
        if learner.consolidates:
            learner.consolidate()
    return time.perf_counter() - t0
