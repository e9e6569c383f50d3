"""A trial's plan: its start location and seed (never shown to the participant) and the
session settings of the participant's condition.

Start locations are numbered 1 … 13 as everywhere (:mod:`backend.sim.task`,
``SessionSpec.start``): the ``fixed`` scheme starts trial k at ``indices[(k-1) % len]``
(the practice trial at ``indices[0]``); the ``random`` scheme draws from every location
with ``numpy.random.default_rng([seed, participant, k])``, so a participant's locations
are reproducible. Seeds are drawn the same way. The virtual platform has no locations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from backend.sessions.factory import SessionSpec
from backend.sim import task as tasks
from backend.storage.models import Study, StudyCondition


@dataclass(frozen=True)
class TrialPlan:
    index: int  # 0: practice; 1..: the real trials
    practice: bool
    start: int | None
    seed: int
    seconds: float


def n_locations() -> int:
    """How many start locations there are (numbered 1 … n)."""
    return tasks.n_locations()


def plan_trial(study: Study, participant_id: int, index: int) -> TrialPlan:
    """The plan of trial ``index`` of a participant (module docstring)."""
    practice = index == 0
    scheme = study.locations or {}
    rng = np.random.default_rng([int(scheme.get("seed", 0)), participant_id, index])
    seed = int(rng.integers(0, 2**31))
    start: int | None = None
    if study.platform == "aibo":
        if scheme.get("scheme") == "fixed" and scheme.get("indices"):
            idx = list(scheme["indices"])
            start = int(idx[max(0, index - 1) % len(idx)])
        elif scheme.get("scheme") == "random":
            start = int(rng.integers(1, n_locations() + 1))
    seconds = study.practice_seconds if practice else study.trial_seconds
    return TrialPlan(index=index, practice=practice, start=start, seed=seed, seconds=seconds)


def trial_spec(
    study: Study,
    cond: StudyCondition,
    plan: TrialPlan,
    *,
    learner_kind: str | None = None,
    learner_params: dict | None = None,
    hold_max_age: int | None = 30,
) -> SessionSpec:
    """The live session of a trial (it stops at its time up); a practice trial never
    learns. ``learner_kind`` and ``learner_params`` override the condition's (a saved start
    policy brings its own)."""
    return SessionSpec(
        platform=study.platform,
        task=study.task if study.platform == "aibo" else None,
        demonstrator="hgc" if cond.hgc_offered else "human",
        learner_kind=learner_kind or cond.learner_kind,
        learner_params=dict(cond.learner_params if learner_params is None else learner_params),
        tau=cond.tau,
        seed=plan.seed,
        start=plan.start,
        hold_max_age=hold_max_age,
        trial_seconds=plan.seconds,
        learning=not plan.practice,
        stop_at_time_up=True,
        keep_learner=study.keep_trial_learners,
    )
