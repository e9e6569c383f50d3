"""What one crowd policy learns from: a *scope*.

A scope has a key (the name its versions are filed under), the platform and task its
sessions play, the sessions whose demonstrations it learns from, the demonstrators left
out, and the learner it trains.

:class:`TaskScope` (``aibo/ugs``, ``aibo/mgs``, ``aibo/goalie``): every human-demonstrated
session of the platform and task outside studies (demonstrator ``human`` or ``hgc``: the
people; ``hcc`` and ``none`` sessions have no human in them), its learner the crowd
trainer's settings. A study's scope (``study/<id>``, its participants' trials, excluded
participants left out, the study's learner) implements the same interface.

The scope only *builds* queries (SQLAlchemy selects); running them is the trainer's.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from backend.crowd.learning import LearnerSpec
from backend.sim.task import TASKS
from backend.storage.models import PlaySession

HUMAN_DEMONSTRATORS = ("human", "hgc")
"""Session demonstrator kinds with a person demonstrating."""


class Scope(ABC):
    """What a crowd policy learns from (module docstring)."""

    key: str
    platform: str
    task: str | None

    @abstractmethod
    def sessions(self) -> Select[tuple[int]]:
        """A one-column select of the database ids of the scope's sessions."""

    @abstractmethod
    def learner(self, db: Session) -> LearnerSpec:
        """The learner (kind, bounded settings) this scope's versions are trained as."""

    def excluded_users(self, db: Session) -> set[int]:
        """Demonstrators (user ids) whose pairs must be left out (none by default)."""
        return set()


@dataclass(frozen=True)
class TaskScope(Scope):
    """The human-demonstrated sessions of one platform and task outside studies."""

    platform: str
    task: str | None
    spec: LearnerSpec

    @property
    def key(self) -> str:  # type: ignore[override]
        return task_scope_key(self.platform, self.task)

    def sessions(self) -> Select[tuple[int]]:
        q = select(PlaySession.id).where(
            PlaySession.platform == self.platform,
            PlaySession.demonstrator.in_(HUMAN_DEMONSTRATORS),
            PlaySession.user_id.is_not(None),
        )
        if self.task is None:
            return q.where(PlaySession.task.is_(None))
        return q.where(PlaySession.task == self.task)

    def learner(self, db: Session) -> LearnerSpec:
        return self.spec


def task_scope_key(platform: str, task: str | None) -> str:
    """``aibo/ugs``; a platform without tasks is just its name."""
    return platform if task is None else f"{platform}/{task}"


def parse_task_scope(key: str) -> tuple[str, str | None]:
    """``"aibo/ugs"`` -> ``("aibo", "ugs")``; ``ValueError`` for anything else."""
    platform, _, task = key.partition("/")
    if platform != "aibo" or task not in TASKS:
        raise ValueError(f"a task scope is aibo/<task> for a task of {list(TASKS)}, got {key!r}")
    return platform, task
