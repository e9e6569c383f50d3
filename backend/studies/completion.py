"""Completion rules: when a trial counts, when a participant is idle, and when the
completion code is released (CrowdPlay-style activity rules).

A trial counts when the participant drove the robot on at least the study's
``min_active_share`` of the trial's ticks: the ticks logged with ``source = demonstrator``
in the trial's first episode, over the trial's length in ticks (so a trial ended early
counts the missing ticks as idle). A participant who gives no input for
``nudge_after`` seconds is nudged; after ``inactive_after`` seconds the trial is ended and
marked inactive (it does not count). A participant is offered up to ``extra_trials``
trials beyond N to make up for trials that did not count; the code is released once N
trials counted and the questionnaire (if any) is answered.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from sqlalchemy import case, func, select
from sqlalchemy.orm import Session

from backend.protocol import Source
from backend.storage.models import Episode, ParticipantTrial, SampleRecord, Study


@dataclass(frozen=True)
class TrialOutcome:
    ticks: int
    active_ticks: int
    active_share: float
    counted: bool
    inactive: bool


def trial_outcome(
    trial_ticks: int, ticks: int, active_ticks: int, min_share: float, inactive: bool = False
) -> TrialOutcome:
    """The verdict on a trial of ``trial_ticks`` nominal ticks, of which ``ticks`` were
    logged and ``active_ticks`` driven by the participant.

    Examples
    --------
    >>> trial_outcome(100, 100, 60, 0.5).counted
    True
    >>> trial_outcome(100, 40, 40, 0.5).counted  # ended early: 40 % of the trial
    False
    """
    share = min(1.0, active_ticks / max(1, trial_ticks))
    return TrialOutcome(
        ticks=ticks,
        active_ticks=active_ticks,
        active_share=share,
        counted=not inactive and share >= min_share,
        inactive=inactive,
    )


def session_activity(db: Session, session_id: int) -> tuple[int, int]:
    """(ticks logged, ticks with ``source = demonstrator``) in the first episode of the
    session (a trial's session runs on after the trial's time is up until it is ended)."""
    first = select(func.min(Episode.id)).where(Episode.session_id == session_id).scalar_subquery()
    row = db.execute(
        select(
            func.count(SampleRecord.id),
            func.coalesce(
                func.sum(case((SampleRecord.source == Source.DEMONSTRATOR, 1), else_=0)), 0
            ),
        ).where(SampleRecord.session_id == session_id, SampleRecord.episode_id == first)
    ).one()
    return int(row[0]), int(row[1])


class Idle(StrEnum):
    ACTIVE = "active"
    NUDGE = "nudge"
    INACTIVE = "inactive"


def idle_verdict(idle_seconds: float, nudge_after: float, inactive_after: float) -> Idle:
    """Whether ``idle_seconds`` without input calls for nothing, a nudge, or ending the
    trial as inactive."""
    if idle_seconds >= inactive_after:
        return Idle.INACTIVE
    if idle_seconds >= nudge_after:
        return Idle.NUDGE
    return Idle.ACTIVE


@dataclass(frozen=True)
class Progress:
    """Where a participant stands against the completion rules."""

    trials_needed: int
    trials_counted: int
    trials_played: int  # real trials ended (practice not included)
    trials_left: int  # trials they may still start
    questionnaire_needed: bool
    questionnaire_done: bool
    complete: bool  # the rules hold: the code may be released
    detail: str


def progress(study: Study, trials: list[ParticipantTrial], questionnaire_done: bool) -> Progress:
    """The participant's :class:`Progress` from their trials (ended or not)."""
    real = [t for t in trials if not t.practice]
    played = [t for t in real if t.ended_at is not None]
    counted = sum(bool(t.counted) for t in played)
    need = study.trials_per_participant
    allowed = need + study.extra_trials
    left = 0 if counted >= need else max(0, allowed - len(real))
    q_needed = bool(study.questionnaire)
    complete = counted >= need and (questionnaire_done or not q_needed)
    if complete:
        detail = "All done."
    elif counted >= need:
        detail = "Please answer the short questionnaire."
    elif left > 0:
        detail = f"{counted} of {need} trials done."
    else:
        detail = (
            f"Only {counted} of {need} trials had enough play to count, and no trials are "
            "left, so no completion code can be given."
        )
    return Progress(
        trials_needed=need,
        trials_counted=counted,
        trials_played=len(played),
        trials_left=left,
        questionnaire_needed=q_needed,
        questionnaire_done=questionnaire_done,
        complete=complete,
        detail=detail,
    )
