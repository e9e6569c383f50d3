"""The field test a crowd version is judged by, and the hand-coded controller's on the
same trials (learned / HCC).

Every version of a scope is tested on the same trials: the task's game, the configured
locations (default all 13), trials per location, trial length and seed
(:func:`backend.sim.field_test.run_field_test`, seeds per trial from
:func:`~backend.sim.task.trial_seed`), so the gate compares like with like. Runs in the
trainer's process, never on the web server's event loop.

Pure CPU work: no database, no asyncio.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from backend.learners.base import Learner
from backend.loop.policy import LearnedPolicy
from backend.sim.field_test import FieldTestResult, run_field_test
from backend.sim.task import get_task


@dataclass(frozen=True)
class FieldTestPlan:
    """Which trials a scope's versions are tested on."""

    task: str
    trials_per_location: int = 1
    locations: tuple[int, ...] | None = None
    max_ticks: int | None = None
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "trials_per_location": self.trials_per_location,
            "locations": None if self.locations is None else list(self.locations),
            "max_ticks": self.max_ticks,
            "seed": self.seed,
        }


@dataclass(frozen=True)
class Outcome:
    """``successes`` of ``trials`` and the full result (``FieldTestResult.to_dict``)."""

    successes: int
    trials: int
    result: dict[str, Any]

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0


Evaluator = Callable[[Learner, FieldTestPlan], Outcome]
"""What the trainer calls to score a version (a test may inject its own)."""


def _outcome(res: FieldTestResult) -> Outcome:
    return Outcome(res.successes, res.attempts, res.to_dict())


def field_test(
    learner: Learner,
    plan: FieldTestPlan,
    progress: Callable[[int, int], None] | None = None,
) -> Outcome:
    """The learner on the plan's trials (predicting never changes it: trials share it)."""
    return _outcome(
        run_field_test(
            lambda: LearnedPolicy(learner, name="crowd"),
            plan.task,
            plan.trials_per_location,
            plan.seed,
            locations=_locations(plan.locations),
            max_ticks=plan.max_ticks,
            progress=progress,
        )
    )


def hcc_field_test(plan: FieldTestPlan) -> Outcome:
    """The task's hand-coded controller on the plan's trials."""
    task = get_task(plan.task)
    return _outcome(
        run_field_test(
            task.make_controller,
            task,
            plan.trials_per_location,
            plan.seed,
            locations=_locations(plan.locations),
            max_ticks=plan.max_ticks,
            name="hcc",
        )
    )


def _locations(locs: Sequence[int] | None) -> list[int] | None:
    return None if locs is None else list(locs)
