"""The study's tasks (thesis ch. 5, Table 5.1) and the thesis' figures.

The tasks themselves — controller, game, start locations, trials per location, titles —
are :mod:`backend.sim.task`, the same objects live sessions and the field test use; this
module adds what only the study needs: its learners, the thesis' success rates and the
issue's targets.
"""

from __future__ import annotations

from backend.sim.task import TASKS, Task, get_task

LEARNERS: tuple[str, ...] = ("sogp", "roger", "lwpr", "roger_temporal", "sogp_prev_action")
"""Learner kinds of the study, in the order of the results table (``roger_temporal``: the
temporal ROGER of issue 20, :mod:`backend.learners.roger_temporal`; ``sogp_prev_action``:
its cheap baseline, SOGP with the previous applied action appended to its input,
:mod:`research.learners.prev_action`)."""

# Thesis Table 5.1, % success over the 13 locations ("–": not reported).
THESIS_PERCENT: dict[str, dict[str, int]] = {
    "ugs": {"hcc": 46, "sogp": 38},
    "mgs": {"hcc": 69, "sogp": 0, "roger_meta": 31},  # 31 %: the §5.3.2 meta-expert protocol
    "goalie": {"hcc": 69, "sogp": 62},
}

# Issue targets on learned / HCC (the thesis reached 38/46 = 0.83, 62/69 = 0.90, 31/69 = 0.45).
TARGET_RATIO: dict[str, float] = {"ugs": 0.9, "mgs": 0.6, "goalie": 0.9}


def check_learner(kind: str) -> str:
    """``kind`` if it is a learner of the study, else ``ValueError``."""
    if kind not in LEARNERS:
        raise ValueError(f"unknown learner {kind!r}; known: {list(LEARNERS)}")
    return kind


__all__ = [
    "LEARNERS",
    "TARGET_RATIO",
    "TASKS",
    "THESIS_PERCENT",
    "Task",
    "check_learner",
    "get_task",
]
