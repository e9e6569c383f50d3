"""A participant's journey on the database: consent, reserving the next trial, recording
a trial's outcome, the questionnaire and completion. Plain synchronous functions on an ORM
session (callers run them off the event loop); each commits what it changes. A step that
does not fit the participant's status raises :class:`StudyRefusalError` (``conflict``)."""

from __future__ import annotations

from datetime import datetime
from urllib.parse import quote

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.storage.models import (
    Episode,
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    QuestionnaireAnswer,
    Study,
    StudyState,
)
from backend.studies.completion import (
    Progress,
    TrialOutcome,
    progress,
    session_activity,
    trial_outcome,
)
from backend.studies.lifecycle import (
    FINAL,
    StudyRefusalError,
    TransitionError,
    check_participant_transition,
)
from backend.studies.trials import plan_trial

P = ParticipantStatus
FINAL_SENTENCES = {
    P.DECLINED: "You declined to take part. Thank you for your time.",
    P.COMPLETED: "You have completed this study. Thank you!",
    P.ABANDONED: "Your place in this study lapsed after a long time without activity.",
    P.EXCLUDED: "Your participation in this study has ended.",
}


def _conflict(detail: str) -> StudyRefusalError:
    return StudyRefusalError("conflict", detail)


def _move(p: Participant, new: ParticipantStatus) -> None:
    try:
        check_participant_transition(p.status, new)
    except TransitionError:
        raise _conflict(FINAL_SENTENCES.get(p.status, "That step does not fit here.")) from None
    p.status = new


def participant_of(db: Session, slug: str, user_id: int) -> tuple[Participant, Study] | None:
    """The participant a user is in the study ``slug``, with the study; None if none."""
    row = db.execute(
        select(Participant, Study)
        .join(Study, Study.id == Participant.study_id)
        .where(Study.slug == slug, Participant.user_id == user_id)
    ).first()
    return None if row is None else (row[0], row[1])


def touch(db: Session, p: Participant, now: datetime, device: str | None = None) -> None:
    """Record a sign of life (the assignment's timeout counts from the last one)."""
    if p.status not in FINAL:
        p.last_seen_at = now
    if device is not None:
        p.device = device
    db.commit()


def consent(db: Session, p: Participant, accept: bool, now: datetime) -> None:
    if p.status is P.CONSENTED and accept:
        return  # a repeated click
    _move(p, P.CONSENTED if accept else P.DECLINED)
    if accept:
        p.consented_at = now
    else:
        p.declined_at = now
    p.last_seen_at = now
    db.commit()


def questionnaire_done(db: Session, p: Participant) -> bool:
    return (
        db.scalar(
            select(QuestionnaireAnswer.id)
            .where(QuestionnaireAnswer.participant_id == p.id)
            .limit(1)
        )
        is not None
    )


def progress_of(db: Session, p: Participant, study: Study) -> Progress:
    return progress(study, list(p.trials), questionnaire_done(db, p))


def unfinished_trial(p: Participant) -> ParticipantTrial | None:
    return next((t for t in p.trials if t.ended_at is None), None)


def reserve_trial(
    db: Session, p: Participant, study: Study, now: datetime, tick_hz: int
) -> tuple[ParticipantTrial, bool]:
    """The participant's unfinished trial (``False``), or a new row for their next one
    (``True``): the practice trial first if the study has one, then trials 1, 2, ...

    Raises
    ------
    StudyRefusalError
        Not consented, finished, no trials left, or the study is closed.
    """
    if p.status in FINAL or p.status is P.ARRIVED:
        raise _conflict(FINAL_SENTENCES.get(p.status, "Please read and accept the consent first."))
    current = unfinished_trial(p)
    if current is not None:
        return current, False
    if study.state is StudyState.CLOSED:
        raise StudyRefusalError("closed", "This study is closed; no more trials can be played.")
    has_practice = any(t.practice for t in p.trials)
    if study.practice and not has_practice:
        index = 0
    else:
        prog = progress_of(db, p, study)
        if prog.trials_left == 0:
            raise _conflict(prog.detail if not prog.complete else "All trials are done.")
        index = max((t.index for t in p.trials), default=0) + 1
    plan = plan_trial(study, p.id, index)
    trial = ParticipantTrial(
        participant_id=p.id,
        index=index,
        practice=plan.practice,
        start_location=plan.start,
        seed=plan.seed,
        trial_ticks=max(1, round(plan.seconds * tick_hz)),
        started_at=now,
    )
    _move(p, P.PRACTISING if plan.practice else P.TRIAL)
    p.current_trial = index
    p.last_seen_at = now
    if p.started_at is None:
        p.started_at = now
    db.add(trial)
    try:
        db.commit()
    except IntegrityError:  # a concurrent request reserved this index first
        db.rollback()
        db.refresh(p)
        again = unfinished_trial(p)
        if again is None:
            raise _conflict("That trial was just started elsewhere.") from None
        return again, False
    return trial, True


def record_outcome(
    db: Session,
    trial: ParticipantTrial,
    study: Study,
    now: datetime,
    *,
    score: int | None = None,
    inactive: bool = False,
) -> TrialOutcome:
    """Close ``trial`` (its session ended and flushed) with its activity from the logged
    ticks; updates the participant's count of trials that counted. Idempotent."""
    if trial.ended_at is not None:
        return TrialOutcome(
            trial.ticks or 0,
            trial.active_ticks or 0,
            trial.active_share or 0.0,
            bool(trial.counted),
            trial.inactive,
        )
    ticks, active = (0, 0) if trial.session_id is None else session_activity(db, trial.session_id)
    out = trial_outcome(trial.trial_ticks, ticks, active, study.min_active_share, inactive)
    trial.ticks, trial.active_ticks, trial.active_share = (
        out.ticks,
        out.active_ticks,
        out.active_share,
    )
    trial.counted = out.counted and not trial.practice
    trial.inactive = out.inactive
    trial.score = score
    if trial.session_id is not None:
        trial.success = db.scalar(
            select(Episode.success)
            .where(Episode.session_id == trial.session_id)
            .order_by(Episode.number)
            .limit(1)
        )
    trial.ended_at = now
    p = trial.participant
    p.trials_counted = sum(bool(t.counted) for t in p.trials if not t.practice)
    p.last_seen_at = now if p.status not in FINAL else p.last_seen_at
    db.commit()
    return out


def submit_questionnaire(
    db: Session,
    p: Participant,
    study: Study,
    likert: list[int],
    free_text: str | None,
    now: datetime,
) -> None:
    """Store the end questionnaire's answers once the trials are done.

    Raises
    ------
    StudyRefusalError
        No questionnaire, trials not done, answered already.
    ValueError
        The answers do not fit the questions (count, range), naming the first wrong one.
    """
    q = study.questionnaire
    if not q:
        raise _conflict("This study has no questionnaire.")
    if p.status in FINAL:
        raise _conflict(FINAL_SENTENCES[p.status])
    prog = progress_of(db, p, study)
    if prog.questionnaire_done:
        raise _conflict("You have answered the questionnaire already.")
    if prog.trials_counted < prog.trials_needed and prog.trials_left > 0:
        raise _conflict("Please play the trials first.")
    items = q.get("likert", [])
    if len(likert) != len(items):
        raise ValueError(f"expected {len(items)} answers, got {len(likert)}")
    for i, (v, item) in enumerate(zip(likert, items, strict=True)):
        if not 1 <= v <= int(item.get("points", 5)):
            raise ValueError(f"answer {i + 1} must be between 1 and {item.get('points', 5)}")
    rows = [
        QuestionnaireAnswer(participant_id=p.id, item=f"likert_{i}", value_int=v, answered_at=now)
        for i, v in enumerate(likert)
    ]
    if q.get("free_text"):
        rows.append(
            QuestionnaireAnswer(
                participant_id=p.id, item="free_text", value_text=free_text or "", answered_at=now
            )
        )
    db.add_all(rows)
    p.last_seen_at = now
    try:
        db.commit()
    except IntegrityError:
        db.rollback()
        raise _conflict("You have answered the questionnaire already.") from None


def redirect_url(template: str | None, code: str) -> str | None:
    """The completion redirect with ``{code}`` filled in (URL-quoted)."""
    return None if not template else template.replace("{code}", quote(code, safe=""))


def complete(db: Session, p: Participant, study: Study, now: datetime) -> str:
    """Release the completion code if the rules hold (idempotent for a completed one).

    Raises
    ------
    StudyRefusalError
        The rules do not hold yet (the sentence says what is missing), or the participant
        declined, was excluded or abandoned.
    """
    if p.status is P.COMPLETED and p.completion_code:
        return p.completion_code
    if p.status in FINAL:
        raise _conflict(FINAL_SENTENCES[p.status])
    prog = progress_of(db, p, study)
    if unfinished_trial(p) is not None:
        raise _conflict("Please finish the trial you are playing first.")
    if not prog.complete:
        raise _conflict(prog.detail)
    _move(p, P.COMPLETED)
    p.completion_code = str(study.completion_codes["completed"])
    p.completed_at = now
    p.last_seen_at = now
    db.commit()
    return p.completion_code


def exclude(db: Session, p: Participant, reason: str, now: datetime) -> None:
    """Flag a participant excluded (their data stays; exports leave them out by default)."""
    if p.status is P.EXCLUDED:
        return
    _move(p, P.EXCLUDED)
    p.excluded_at = now
    p.exclude_reason = reason
    db.commit()
