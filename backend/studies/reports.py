"""What the researcher sees of a study: counts per condition and status, the participant
table (filter, sort, paging) with each participant's trial figures, arrivals and
completions over time, and the rows of the CSV downloads. Plain queries on an ORM session.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.storage.lag import reaction_lags
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    QuestionnaireAnswer,
    Study,
    StudyCondition,
    as_utc,
)
from backend.studies.assignment import condition_counts
from backend.studies.reliability import Judgement

SORTS = {
    "id": Participant.id,
    "arrived_at": Participant.arrived_at,
    "last_seen_at": Participant.last_seen_at,
    "status": Participant.status,
    "trials_counted": Participant.trials_counted,
    "platform_pid": Participant.platform_pid,
    "condition": Participant.condition_id,
}


def counts(db: Session, study: Study, now: datetime) -> list[dict[str, Any]]:
    """Per condition: its name, target, balance count (what assignment compares) and the
    number of participants in each status."""
    holding = condition_counts(db, study, now)
    by: dict[int, dict[str, int]] = {
        c.id: {s.value: 0 for s in ParticipantStatus} for c in study.conditions
    }
    for cid, status, n in db.execute(
        select(Participant.condition_id, Participant.status, func.count(Participant.id))
        .where(Participant.study_id == study.id)
        .group_by(Participant.condition_id, Participant.status)
    ):
        by[int(cid)][ParticipantStatus(status).value] = int(n)
    return [
        {
            "condition_id": c.id,
            "name": c.name,
            "target": study.target_per_condition,
            "holding": holding.get(c.id, 0),
            "by_status": by[c.id],
        }
        for c in study.conditions
    ]


@dataclass
class ParticipantFigures:
    participant: Participant
    condition: str
    trials_played: int
    active_share: float | None
    lag_p50: float | None
    flags: list[str] = field(default_factory=list)


def _figures(db: Session, p: Participant, names: dict[int, str]) -> ParticipantFigures:
    real = [t for t in p.trials if not t.practice and t.ended_at is not None]
    shares = [t.active_share for t in real if t.active_share is not None]
    sessions = [t.session_id for t in p.trials if t.session_id is not None and not t.practice]
    lags = reaction_lags(db, sessions)
    flags = []
    if p.status is ParticipantStatus.EXCLUDED:
        flags.append("excluded")
    if any(t.inactive for t in real):
        flags.append("inactive_trial")
    if any(t.counted is False for t in real):
        flags.append("trial_not_counted")
    return ParticipantFigures(
        participant=p,
        condition=names.get(p.condition_id, "?"),
        trials_played=len(real),
        active_share=float(np.mean(shares)) if shares else None,
        lag_p50=float(np.percentile(lags, 50)) if lags.size else None,
        flags=flags,
    )


def participant_page(
    db: Session,
    study: Study,
    *,
    status: ParticipantStatus | None = None,
    condition_id: int | None = None,
    search: str | None = None,
    sort: str = "id",
    descending: bool = False,
    limit: int = 50,
    offset: int = 0,
) -> tuple[int, list[ParticipantFigures]]:
    """(total matching, one page of rows with their figures)."""
    q = select(Participant).where(Participant.study_id == study.id)
    if status is not None:
        q = q.where(Participant.status == status)
    if condition_id is not None:
        q = q.where(Participant.condition_id == condition_id)
    if search:
        q = q.where(Participant.platform_pid.contains(search, autoescape=True))
    total = int(db.scalar(select(func.count()).select_from(q.subquery())) or 0)
    col = SORTS[sort]
    q = (
        q.order_by(col.desc() if descending else col.asc(), Participant.id)
        .limit(limit)
        .offset(offset)
    )
    names = {c.id: c.name for c in study.conditions}
    return total, [_figures(db, p, names) for p in db.scalars(q)]


def timeline(db: Session, study: Study) -> list[dict[str, Any]]:
    """Cumulative arrivals and completions at each arrival or completion, in time order."""
    events: list[tuple[datetime, int, int]] = []
    for arrived, completed in db.execute(
        select(Participant.arrived_at, Participant.completed_at).where(
            Participant.study_id == study.id
        )
    ):
        events.append((as_utc(arrived), 1, 0))
        if completed is not None:
            events.append((as_utc(completed), 0, 1))
    events.sort(key=lambda e: as_utc(e[0]))
    out, a, c = [], 0, 0
    for t, da, dc in events:
        a, c = a + da, c + dc
        out.append({"t": t, "arrived": a, "completed": c})
    return out


PARTICIPANT_COLUMNS = (
    "participant", "platform", "platform_pid", "platform_study", "platform_session",
    "condition", "status", "current_trial", "trials_played", "trials_counted",
    "active_share", "lag_p50", "reliability", "reliability_frames", "flags", "device",
    "arrived_at", "consented_at", "declined_at", "completed_at", "abandoned_at", "excluded_at",
    "exclude_reason", "completion_code", "entry_params",
)  # fmt: skip


def participant_rows(
    db: Session,
    study: Study,
    include_excluded: bool = False,
    reliability: dict[int, Judgement] | None = None,
) -> Iterator[Sequence[Any]]:
    """Rows of the participants CSV (:data:`PARTICIPANT_COLUMNS`), oldest first;
    ``reliability`` maps participant ids to their estimate (:mod:`.reliability`)."""
    judged = reliability or {}
    names = {c.id: c.name for c in study.conditions}
    q = select(Participant).where(Participant.study_id == study.id).order_by(Participant.id)
    if not include_excluded:
        q = q.where(Participant.status != ParticipantStatus.EXCLUDED)
    for p in db.scalars(q):
        f = _figures(db, p, names)
        j = judged.get(p.id)
        yield (
            p.id, p.platform, p.platform_pid, p.platform_study, p.platform_session,
            f.condition, p.status.value, p.current_trial, f.trials_played, p.trials_counted,
            f.active_share, f.lag_p50, None if j is None else j.reliability,
            None if j is None else j.frames, ";".join(f.flags), p.device, p.arrived_at,
            p.consented_at, p.declined_at, p.completed_at, p.abandoned_at, p.excluded_at,
            p.exclude_reason, p.completion_code, json.dumps(p.entry_params, sort_keys=True),
        )  # fmt: skip


ANSWER_COLUMNS = (
    "participant",
    "platform_pid",
    "condition",
    "item",
    "prompt",
    "value",
    "answered_at",
)


def answer_rows(
    db: Session, study: Study, include_excluded: bool = False
) -> Iterator[Sequence[Any]]:
    """Rows of the questionnaire CSV (:data:`ANSWER_COLUMNS`)."""
    q = study.questionnaire or {}
    prompts = {f"likert_{i}": it.get("prompt", "") for i, it in enumerate(q.get("likert", []))}
    prompts["free_text"] = q.get("free_text") or ""
    sel = (
        select(QuestionnaireAnswer, Participant.platform_pid, StudyCondition.name)
        .join(Participant, Participant.id == QuestionnaireAnswer.participant_id)
        .join(StudyCondition, StudyCondition.id == Participant.condition_id)
        .where(Participant.study_id == study.id)
        .order_by(Participant.id, QuestionnaireAnswer.id)
    )
    if not include_excluded:
        sel = sel.where(Participant.status != ParticipantStatus.EXCLUDED)
    for a, pid, cond in db.execute(sel):
        value = a.value_int if a.value_int is not None else a.value_text
        yield (a.participant_id, pid, cond, a.item, prompts.get(a.item, ""), value, a.answered_at)


def trials_of(db: Session, participant_id: int) -> list[ParticipantTrial]:
    return list(
        db.scalars(
            select(ParticipantTrial)
            .where(ParticipantTrial.participant_id == participant_id)
            .order_by(ParticipantTrial.index)
        )
    )
