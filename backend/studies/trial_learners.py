"""The learners a study's trials saved (each real trial that learned something saves its
learner as a policy at its end, unless the study keeps none; docs/studies.md): how many,
how large, and their deletion in one go, for a study that kept gigabytes of them.

A study's trial learner is a policy learned in one of its trials' sessions. Deleting them
leaves alone the ones still in use: a study condition's start policy, a crowd version
(whose policy row is the version's), a shootout's opponent. Deleting a policy deletes its
field-test evaluations with it; the trials, their samples and the sessions stay.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import CompoundSelect, Select, case, delete, func, select, union
from sqlalchemy.orm import Session

from backend.storage.models import (
    CrowdVersion,
    Participant,
    ParticipantTrial,
    Policy,
    Shootout,
    Study,
    StudyCondition,
)


@dataclass(frozen=True)
class TrialLearnerTotals:
    """``count`` policies of ``bytes`` saved learner data, of which ``in_use`` are held
    (a condition starts from them, a crowd version or shootout holds them)."""

    count: int
    bytes: int
    in_use: int


def _of_study(q: Select, study: Study) -> Select:
    """``q`` (over ``Policy``) narrowed to the policies learned in the study's trials."""
    return (
        q.join(ParticipantTrial, ParticipantTrial.session_id == Policy.session_id)
        .join(Participant, Participant.id == ParticipantTrial.participant_id)
        .where(Participant.study_id == study.id)
    )


def _held() -> CompoundSelect:
    # NULLs left out: ``NOT IN`` a set holding one is never true
    return union(
        select(StudyCondition.start_policy_id).where(StudyCondition.start_policy_id.is_not(None)),
        select(CrowdVersion.policy_id),
        select(Shootout.policy_id).where(Shootout.policy_id.is_not(None)),
    )


CHUNK = 500
"""Policies deleted per statement (SQLite bounds a statement's parameters)."""


def totals(db: Session, study: Study) -> TrialLearnerTotals:
    """How many learners the study's trials saved, their size, and how many are in use."""
    count, size, held = db.execute(
        _of_study(
            select(
                func.count(Policy.id),
                func.coalesce(func.sum(func.length(Policy.snapshot)), 0),
                func.count(case((Policy.id.in_(_held()), 1))),
            ),
            study,
        )
    ).one()
    return TrialLearnerTotals(int(count), int(size), int(held))


def delete_unused(db: Session, study: Study) -> TrialLearnerTotals:
    """Delete the study's trial learners that nothing holds (commits); what was deleted."""
    doomed = db.execute(
        _of_study(select(Policy.id, func.length(Policy.snapshot)), study).where(
            Policy.id.not_in(_held())
        )
    ).all()
    for at in range(0, len(doomed), CHUNK):
        part = [int(i) for i, _ in doomed[at : at + CHUNK]]
        db.execute(delete(Policy).where(Policy.id.in_(part)))
    db.commit()
    return TrialLearnerTotals(len(doomed), sum(int(n or 0) for _, n in doomed), 0)
