"""What one crowd policy learns from: a *scope*.

A scope has a key (the name its versions are filed under), the platform and task its
sessions play, the sessions whose demonstrations it learns from, the demonstrators left
out, and the learner it trains.

:class:`TaskScope` (``aibo/ugs``, ``aibo/mgs``, ``aibo/goalie``): every human-demonstrated
session of the platform and task outside studies (demonstrator ``human`` or ``hgc``: the
people; ``hcc`` and ``none`` sessions have no human in them; a study's trials belong to
the study), its learner the crowd trainer's settings.

:class:`StudyScope` (``study/<id>``): the real (not practice) trials of a study's
participants, excluded participants left out (also those excluded after their pairs were
read), its learner the study's: the condition that starts from the crowd policy (else the
first condition), its kind and bounded settings as the researcher gave them, the training
set capped as for the task scopes. Every study on the AIBO with a task that is not a draft
has one (:func:`study_scopes`).

The scope only *builds* queries (SQLAlchemy selects); running them is the trainer's.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from backend.crowd.learning import TASK_DEFAULTS, LearnerSpec
from backend.sim.task import TASKS
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    PlaySession,
    Shootout,
    StartPolicy,
    Study,
    StudyCondition,
    StudyState,
)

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
        trials = select(ParticipantTrial.session_id).where(ParticipantTrial.session_id.is_not(None))
        shootouts = select(Shootout.session_id).where(Shootout.session_id.is_not(None))
        q = select(PlaySession.id).where(
            PlaySession.platform == self.platform,
            PlaySession.demonstrator.in_(HUMAN_DEMONSTRATORS),
            PlaySession.user_id.is_not(None),
            PlaySession.id.not_in(trials),
            PlaySession.id.not_in(shootouts),
        )
        if self.task is None:
            return q.where(PlaySession.task.is_(None))
        return q.where(PlaySession.task == self.task)

    def learner(self, db: Session) -> LearnerSpec:
        return self.spec


@dataclass(frozen=True)
class StudyScope(Scope):
    """The real trials of one study's participants (module docstring)."""

    study_id: int
    platform: str
    task: str | None

    @property
    def key(self) -> str:  # type: ignore[override]
        return study_scope_key(self.study_id)

    def sessions(self) -> Select[tuple[int]]:
        return (
            select(ParticipantTrial.session_id)
            .join(Participant, Participant.id == ParticipantTrial.participant_id)
            .where(
                Participant.study_id == self.study_id,
                Participant.status != ParticipantStatus.EXCLUDED,
                ParticipantTrial.practice.is_(False),
                ParticipantTrial.session_id.is_not(None),
            )
        )

    def learner(self, db: Session) -> LearnerSpec:
        conditions = list(
            db.scalars(
                select(StudyCondition)
                .where(StudyCondition.study_id == self.study_id)
                .order_by(StudyCondition.position)
            )
        )
        if not conditions:
            raise ValueError(f"study {self.study_id} has no conditions")
        cond = next((c for c in conditions if c.start_policy is StartPolicy.CROWD), conditions[0])
        _, cap = TASK_DEFAULTS.get(self.task, TASK_DEFAULTS[None])
        return LearnerSpec(cond.learner_kind, dict(cond.learner_params or {}), cap)

    def excluded_users(self, db: Session) -> set[int]:
        return {
            int(u)
            for u in db.scalars(
                select(Participant.user_id).where(
                    Participant.study_id == self.study_id,
                    Participant.status == ParticipantStatus.EXCLUDED,
                )
            )
        }


def study_scopes(db: Session) -> list[Scope]:
    """A scope for every study on the AIBO with a task that is not a draft."""
    rows = db.execute(
        select(Study.id, Study.platform, Study.task)
        .where(Study.state != StudyState.DRAFT, Study.platform == "aibo", Study.task.is_not(None))
        .order_by(Study.id)
    ).all()
    return [StudyScope(int(i), p, t) for i, p, t in rows]


def study_scope_key(study_id: int) -> str:
    """``study/12``."""
    return f"study/{int(study_id)}"


def task_scope_key(platform: str, task: str | None) -> str:
    """``aibo/ugs``; a platform without tasks is just its name."""
    return platform if task is None else f"{platform}/{task}"


def robot_name(scope: str, number: int) -> str:
    """How the leaderboard names a scope's crowd policy: ``crowd robot (ugs, version 3)``,
    ``crowd robot (study 12, version 1)``."""
    where = scope.split("/", 1)[1] if scope.startswith("aibo/") else scope.replace("/", " ")
    return f"crowd robot ({where}, version {number})"


def parse_task_scope(key: str) -> tuple[str, str | None]:
    """``"aibo/ugs"`` -> ``("aibo", "ugs")``; ``ValueError`` for anything else."""
    platform, _, task = key.partition("/")
    if platform != "aibo" or task not in TASKS:
        raise ValueError(f"a task scope is aibo/<task> for a task of {list(TASKS)}, got {key!r}")
    return platform, task
