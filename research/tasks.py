"""The three soccer tasks of the study (thesis ch. 5, Table 5.1) and the thesis' figures.

A study task names its demonstrator (a hand-coded controller of
:mod:`backend.sim.controllers`), the field-test task it is scored on and the number of trials
per location the thesis used (3 shots for the scorers, 5 for the goalie).
"""

from __future__ import annotations

from dataclasses import dataclass

LEARNERS: tuple[str, ...] = ("sogp", "roger", "lwpr")
"""Learner kinds of the study, in the order of the results table."""


@dataclass(frozen=True, slots=True)
class StudyTask:
    """One soccer task: its demonstrator, field-test task and trials per location."""

    name: str
    controller: str
    field_task: str
    trials_per_location: int
    title: str


TASKS: dict[str, StudyTask] = {
    "ugs": StudyTask("ugs", "ugs", "score", 3, "Unimap goal scorer"),
    "mgs": StudyTask("mgs", "mgs", "score", 3, "Multimap goal scorer"),
    "goalie": StudyTask("goalie", "goalie", "goalie", 5, "Goalie"),
}

# Thesis Table 5.1, % success over the 13 locations ("–": not reported).
THESIS_PERCENT: dict[str, dict[str, int]] = {
    "ugs": {"hcc": 46, "sogp": 38},
    "mgs": {"hcc": 69, "sogp": 0, "roger_meta": 31},  # 31 %: the §5.3.2 meta-expert protocol
    "goalie": {"hcc": 69, "sogp": 62},
}

# Issue targets on learned / HCC (the thesis reached 38/46 = 0.83, 62/69 = 0.90, 31/69 = 0.45).
TARGET_RATIO: dict[str, float] = {"ugs": 0.9, "mgs": 0.6, "goalie": 0.9}


def get_task(name: str) -> StudyTask:
    """The study task ``name`` (``ugs``, ``mgs`` or ``goalie``); ``ValueError`` otherwise."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {sorted(TASKS)}") from None


def check_learner(kind: str) -> str:
    """``kind`` if it is a learner of the study, else ``ValueError``."""
    if kind not in LEARNERS:
        raise ValueError(f"unknown learner {kind!r}; known: {list(LEARNERS)}")
    return kind
