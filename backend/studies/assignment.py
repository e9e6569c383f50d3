"""Balanced condition assignment by server-side counts (psiTurk style).

A condition's count is its completed participants plus its unfinished ones (arrived,
consented, practising, in a trial) seen within the study's ``abandon_after_seconds``; an
unfinished participant not seen for longer is marked ``abandoned`` and frees the slot. A
newcomer goes to the condition with the lowest count (the first such in the study's order)
among those below ``target_per_condition``; when none is, the study is full (come back
when the oldest unfinished slot may time out) or finished (every slot completed).

Concurrency: an assignment is one transaction that first locks the study — ``SELECT … FOR
UPDATE`` of its row on PostgreSQL, ``BEGIN IMMEDIATE`` (the database's one write lock) on
SQLite — then re-reads the counts, so simultaneous arrivals are served one after another
and no condition is over-filled. The same lock makes a platform id's second arrival find
the first one's participant instead of making another.
"""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, sessionmaker

from backend.storage.models import (
    Participant,
    ParticipantStatus,
    Study,
    StudyCondition,
    User,
    UserKind,
    as_utc,
)
from backend.studies.entry import Entry
from backend.studies.lifecycle import UNFINISHED, StudyRefusalError, check_accepting


@dataclass(frozen=True)
class Assignment:
    participant_id: int
    user_id: int
    condition_id: int
    resumed: bool  # an earlier arrival with the same platform id


def lock_study(db: Session, study_id: int) -> Study | None:
    """Begin the transaction by locking the study (module docstring); the study row."""
    conn = db.connection()
    if conn.dialect.name == "sqlite":
        # pysqlite opens transactions lazily; this one must take the write lock first.
        if not conn.connection.driver_connection.in_transaction:  # type: ignore[union-attr]
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        return db.get(Study, study_id, populate_existing=True)
    return db.scalar(
        select(Study)
        .where(Study.id == study_id)
        .with_for_update()
        .execution_options(populate_existing=True)
    )


def timeout_cutoff(study: Study, now: datetime) -> datetime:
    return now - timedelta(seconds=study.abandon_after_seconds)


def mark_abandoned(db: Session, study: Study, now: datetime) -> int:
    """Mark the study's unfinished participants not seen since the cutoff abandoned;
    how many were."""
    res = db.execute(
        update(Participant)
        .where(
            Participant.study_id == study.id,
            Participant.status.in_(UNFINISHED),
            Participant.last_seen_at < timeout_cutoff(study, now),
        )
        .values(status=ParticipantStatus.ABANDONED, abandoned_at=now)
        .execution_options(synchronize_session=False)
    )
    return int(res.rowcount or 0)


def condition_counts(db: Session, study: Study, now: datetime) -> dict[int, int]:
    """Each condition's count: completed + unfinished and not timed out."""
    cutoff = timeout_cutoff(study, now)
    holding = (Participant.status == ParticipantStatus.COMPLETED) | (
        Participant.status.in_(UNFINISHED) & (Participant.last_seen_at >= cutoff)
    )
    rows = db.execute(
        select(Participant.condition_id, func.count(Participant.id))
        .where(Participant.study_id == study.id, holding)
        .group_by(Participant.condition_id)
    )
    counts = {c.id: 0 for c in study.conditions}
    counts.update({int(cid): int(n) for cid, n in rows})
    return counts


def choose_condition(
    conditions: Sequence[StudyCondition], counts: dict[int, int], target: int
) -> StudyCondition | None:
    """The condition with the lowest count below ``target`` (first in order on ties)."""
    open_ = [c for c in conditions if counts.get(c.id, 0) < target]
    return min(open_, key=lambda c: (counts.get(c.id, 0), c.position, c.id), default=None)


def _full(db: Session, study: Study, now: datetime) -> StudyRefusalError:
    oldest = db.scalar(
        select(func.min(Participant.last_seen_at)).where(
            Participant.study_id == study.id, Participant.status.in_(UNFINISHED)
        )
    )
    if oldest is None:
        return StudyRefusalError(
            "finished", "This study has all the participants it needs. Thank you!"
        )
    wait = (as_utc(oldest) + timedelta(seconds=study.abandon_after_seconds) - now).total_seconds()
    return StudyRefusalError(
        "full",
        "Every place in this study is taken right now. A place may free up soon: please "
        "try again in a few minutes.",
        max(1.0, wait),
    )


def _existing(db: Session, study_id: int, entry: Entry) -> Participant | None:
    if entry.pid is None:
        return None
    return db.scalar(
        select(Participant).where(
            Participant.study_id == study_id,
            Participant.platform == entry.platform,
            Participant.platform_pid == entry.pid,
        )
    )


def assign(
    make_session: sessionmaker[Session],
    study_id: int,
    entry: Entry,
    now: datetime,
    paused_retry_seconds: float = 600.0,
) -> Assignment:
    """Assign a newcomer (or find the earlier arrival with the same platform id), in one
    locked transaction; a new participant gets a guest account of their own.

    Raises
    ------
    StudyRefusalError
        The study is not open, or full, or finished.
    LookupError
        No such study.
    """
    with make_session() as db:
        study = lock_study(db, study_id)
        if study is None:
            raise LookupError(f"no study {study_id}")
        found = _existing(db, study_id, entry)
        if found is not None:
            db.commit()
            return Assignment(found.id, found.user_id, found.condition_id, resumed=True)
        check_accepting(study, now, paused_retry_seconds)
        mark_abandoned(db, study, now)
        counts = condition_counts(db, study, now)
        cond = choose_condition(study.conditions, counts, study.target_per_condition)
        if cond is None:
            refusal = _full(db, study, now)
            db.commit()  # keep the abandoned marks
            raise refusal
        user = User(username=f"participant-{secrets.token_hex(6)}", kind=UserKind.GUEST)
        db.add(user)
        db.flush()
        p = Participant(
            study_id=study.id,
            condition_id=cond.id,
            user_id=user.id,
            platform=entry.platform,
            platform_pid=entry.pid,
            platform_study=entry.platform_study,
            platform_session=entry.platform_session,
            submit_to=entry.submit_to,
            entry_params=dict(entry.recorded),
            status=ParticipantStatus.ARRIVED,
            arrived_at=now,
            last_seen_at=now,
        )
        db.add(p)
        db.flush()
        out = Assignment(p.id, user.id, cond.id, resumed=False)
        db.commit()
        return out
