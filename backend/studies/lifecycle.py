"""The state machines of a study and of a participant, and the refusals a participant
gets when a study cannot take them.

Study: ``draft`` → ``open`` ⇄ ``paused`` → ``closed`` (a draft may also be closed; a closed
study stays closed). Only a draft's conditions and session settings may change.

Participant: ``arrived`` → ``consented`` or ``declined``; ``consented`` → ``practising``
(if the study has a practice trial) → ``trial`` (k of N, ``current_trial``) → ``completed``.
Any unfinished participant becomes ``abandoned`` when their assignment times out, and any
participant may be ``excluded`` by the researcher (data kept, flagged). ``declined``,
``completed``, ``abandoned`` and ``excluded`` are final.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from backend.storage.models import ParticipantStatus, Study, StudyState, as_utc

S, P = StudyState, ParticipantStatus

STUDY_TRANSITIONS: dict[StudyState, frozenset[StudyState]] = {
    S.DRAFT: frozenset({S.OPEN, S.CLOSED}),
    S.OPEN: frozenset({S.PAUSED, S.CLOSED}),
    S.PAUSED: frozenset({S.OPEN, S.CLOSED}),
    S.CLOSED: frozenset(),
}

# Participants who hold a slot while their assignment has not timed out.
UNFINISHED: frozenset[ParticipantStatus] = frozenset(
    {P.ARRIVED, P.CONSENTED, P.PRACTISING, P.TRIAL}
)
FINAL: frozenset[ParticipantStatus] = frozenset({P.DECLINED, P.COMPLETED, P.ABANDONED, P.EXCLUDED})

PARTICIPANT_TRANSITIONS: dict[ParticipantStatus, frozenset[ParticipantStatus]] = {
    P.ARRIVED: frozenset({P.CONSENTED, P.DECLINED, P.ABANDONED, P.EXCLUDED}),
    P.CONSENTED: frozenset({P.PRACTISING, P.TRIAL, P.ABANDONED, P.EXCLUDED}),
    P.PRACTISING: frozenset({P.TRIAL, P.ABANDONED, P.EXCLUDED}),
    P.TRIAL: frozenset({P.TRIAL, P.COMPLETED, P.ABANDONED, P.EXCLUDED}),
    P.COMPLETED: frozenset({P.EXCLUDED}),
    P.DECLINED: frozenset({P.EXCLUDED}),
    P.ABANDONED: frozenset({P.EXCLUDED}),
    P.EXCLUDED: frozenset(),
}


class TransitionError(ValueError):
    """A state change the machine does not allow."""


def check_study_transition(current: StudyState, new: StudyState) -> None:
    if new not in STUDY_TRANSITIONS[current]:
        raise TransitionError(f"a {current.value} study cannot become {new.value}")


def check_participant_transition(current: ParticipantStatus, new: ParticipantStatus) -> None:
    if new not in PARTICIPANT_TRANSITIONS[current]:
        raise TransitionError(f"a {current.value} participant cannot become {new.value}")


@dataclass
class StudyRefusalError(Exception):
    """Why a participant cannot enter or go on, in a sentence they can read.

    ``reason``: ``not_open`` (before its window), ``closed``, ``paused``, ``full``,
    ``finished`` (every slot completed), ``capacity`` (the server is full), or
    ``conflict`` (the step does not fit the participant's status). ``retry_after``:
    seconds until trying again makes sense, when known.
    """

    reason: str
    detail: str
    retry_after: float | None = None

    def __str__(self) -> str:
        return self.detail


def check_accepting(study: Study, now: datetime, paused_retry_seconds: float) -> None:
    """Raise :class:`StudyRefusalError` unless ``study`` takes participants at ``now``."""
    if study.state is StudyState.PAUSED:
        raise StudyRefusalError(
            "paused",
            "This study is paused for a moment. Please come back a little later.",
            paused_retry_seconds,
        )
    if study.state is not StudyState.OPEN or (
        study.closes_at is not None and now >= as_utc(study.closes_at)
    ):
        raise StudyRefusalError("closed", "This study is closed and takes no more participants.")
    if study.opens_at is not None and now < as_utc(study.opens_at):
        wait = (as_utc(study.opens_at) - now).total_seconds()
        raise StudyRefusalError(
            "not_open",
            f"This study opens at {as_utc(study.opens_at):%Y-%m-%d %H:%M} UTC. "
            "Please come back then.",
            wait,
        )
