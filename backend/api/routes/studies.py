"""Crowd studies, the researcher's side: create and edit a study and its conditions, open /
pause / close it, see counts per condition and status, the participants (filter, sort,
paging) and their arrivals over time, exclude a participant, end a participant's live
session, and download participants and questionnaire answers as CSV.

Admins manage every study; a ``researcher`` (a role an admin grants with ``PUT
/api/studies/researchers/{user_id}``) only their own, and another's is 404. Everyone else
gets 403 (``backend/api/study_deps.py``).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, status
from fastapi.responses import FileResponse, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from backend.api.deps import AdminUser, RegistryDep, SessionDep, SettingsDep, visible_policy
from backend.api.errors import unprocessable
from backend.api.ids import Offset, PathRowId
from backend.api.routes.participate import finish_trial
from backend.api.routes.sessions import LearnerInternals, learner_internals_of
from backend.api.study_deps import ClockDep, StudyManager, managed_study
from backend.api.study_exports import MEDIA_TYPES, SUFFIXES, ExportJob, StudyExportRunner
from backend.api.study_schemas import (
    ConditionIn,
    ConditionOut,
    ExcludeBody,
    LiveTrial,
    ParticipantPage,
    ParticipantRow,
    ResearcherGrant,
    ResearcherOut,
    StudyCounts,
    StudyCreate,
    StudyOut,
    StudyStateChange,
    StudyUpdate,
    TimelinePoint,
    TrialLearnersOut,
)
from backend.core.config import Settings
from backend.learners.base import LearnerFormatError
from backend.protocol import Frame
from backend.sessions.registry import SessionRegistry
from backend.sessions.snapshot import learner_from_bytes
from backend.storage.live_snapshots import load_snapshot, snapshot_age_seconds
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    PlaySession,
    Policy,
    Role,
    SessionState,
    StartPolicy,
    Study,
    StudyCondition,
    StudyState,
    User,
    UserKind,
    as_utc,
)
from backend.studies import journey, reports, trial_learners
from backend.studies import reliability as study_reliability
from backend.studies.lifecycle import TransitionError, check_study_transition
from backend.studies.trials import n_locations, plan_trial, trial_spec

router = APIRouter(prefix="/api/studies", tags=["studies"])

# What an edit may set to null (it clears them); any other field given as null is a 422,
# never a half-applied edit (a null list or count would break every later read).
CLEARABLE = frozenset({"questionnaire", "opens_at", "closes_at", "completion_redirect", "task"})
DRAFT_ONLY = (
    "slug", "platform", "task", "trials_per_participant", "trial_seconds", "locations",
    "practice", "practice_seconds", "questionnaire", "conditions",
)  # fmt: skip


def study_out(s: Study) -> StudyOut:
    return StudyOut(
        id=s.id,
        slug=s.slug,
        link=f"/s/{s.slug}",
        state=s.state.value,  # type: ignore[arg-type]
        owner_id=s.owner_id,
        created_at=s.created_at,
        updated_at=s.updated_at,
        title=s.title,
        description=s.description,
        expected_minutes=s.expected_minutes,
        platform=s.platform,
        task=s.task,
        trials_per_participant=s.trials_per_participant,
        trial_seconds=s.trial_seconds,
        extra_trials=s.extra_trials,
        locations=s.locations,  # type: ignore[arg-type]
        practice=s.practice,
        practice_seconds=s.practice_seconds,
        consent_md=s.consent_md,
        instructions_md=s.instructions_md,
        questionnaire=s.questionnaire,  # type: ignore[arg-type]
        target_per_condition=s.target_per_condition,
        opens_at=s.opens_at,
        closes_at=s.closes_at,
        completion_codes=s.completion_codes,  # type: ignore[arg-type]
        completion_redirect=s.completion_redirect,
        entry_params=list(s.entry_params or []),
        min_active_share=s.min_active_share,
        abandon_after_seconds=s.abandon_after_seconds,
        keep_trial_learners=s.keep_trial_learners,
        conditions=[
            ConditionOut(
                id=c.id,
                position=c.position,
                name=c.name,
                learner_kind=c.learner_kind,
                learner_params=c.learner_params or {},
                tau=c.tau,
                hgc_offered=c.hgc_offered,
                start_policy=c.start_policy.value,  # type: ignore[arg-type]
                start_policy_id=c.start_policy_id,
            )
            for c in s.conditions
        ],
    )


def _conditions(
    db: Session, user: User, study: Study, given: Sequence[ConditionIn], settings: Settings
) -> list[StudyCondition]:
    """Validated condition rows: each condition's trial session must be buildable."""
    names = [c.name for c in given]
    if len(set(names)) != len(names):
        raise unprocessable("condition names must differ", "conditions")
    out = []
    for i, c in enumerate(given):
        kind, params = c.learner_kind, dict(c.learner_params)
        if c.start_policy == "crowd" and (study.platform != "aibo" or study.task is None):
            # a crowd policy is field-tested on the task (backend/crowd/, docs/crowd.md)
            raise unprocessable(
                "a crowd start policy needs an aibo study with a task", "conditions", i
            )
        if c.start_policy == "policy":
            if c.start_policy_id is None:
                raise unprocessable("start_policy 'policy' needs start_policy_id", "conditions", i)
            policy = visible_policy(db, user, c.start_policy_id)
            kind, params = policy.kind, dict(policy.params)
        row = StudyCondition(
            position=i,
            name=c.name,
            learner_kind=kind,
            learner_params=params,
            tau=c.tau,
            hgc_offered=c.hgc_offered,
            start_policy=StartPolicy(c.start_policy),
            start_policy_id=c.start_policy_id if c.start_policy == "policy" else None,
        )
        if c.hgc_offered and study.platform != "aibo":
            raise unprocessable("the human-gated helper needs the aibo platform", "conditions", i)
        for index in (0, 1):
            spec = trial_spec(study, row, plan_trial(study, 0, index))
            try:
                spec.check()
            except (ValueError, ValidationError, LearnerFormatError) as exc:
                raise unprocessable(str(exc), "conditions", i) from None
        out.append(row)
    return out


def _check_window(study: Study) -> None:
    if study.opens_at and study.closes_at and study.opens_at >= study.closes_at:
        raise unprocessable("closes_at must be after opens_at", "closes_at")
    if study.locations.get("scheme") == "fixed":
        n = n_locations()
        if any(not 1 <= i <= n for i in study.locations.get("indices", [])):
            raise unprocessable(f"start locations are 1..{n}", "locations")


def _commit_unique_slug(db: Session) -> None:
    try:
        db.commit()
    except IntegrityError:
        db.rollback()
        raise HTTPException(status.HTTP_409_CONFLICT, "that slug is taken") from None


@router.post("", status_code=status.HTTP_201_CREATED)
def create_study(
    body: StudyCreate, user: StudyManager, db: SessionDep, settings: SettingsDep, clock: ClockDep
) -> StudyOut:
    """A new study (a draft: participants see it once it is opened)."""
    fields = body.model_dump(exclude={"conditions"})
    fields["min_active_share"] = (
        settings.study_min_active_share if body.min_active_share is None else body.min_active_share
    )
    fields["abandon_after_seconds"] = (
        settings.study_abandon_after_seconds
        if body.abandon_after_seconds is None
        else body.abandon_after_seconds
    )
    if body.platform != "aibo":
        fields["task"] = None
    study = Study(**fields, owner_id=user.id, state=StudyState.DRAFT, updated_at=clock())
    _check_window(study)
    study.conditions = _conditions(db, user, study, body.conditions, settings)
    db.add(study)
    _commit_unique_slug(db)
    return study_out(study)


@router.get("")
def list_studies(user: StudyManager, db: SessionDep) -> list[StudyOut]:
    """My studies (an admin: every study), newest first."""
    q = select(Study).order_by(Study.id.desc())
    if user.role is not Role.ADMIN:
        q = q.where(Study.owner_id == user.id)
    return [study_out(s) for s in db.scalars(q)]


@router.put("/researchers/{user_id}")
def grant_researcher(
    user_id: PathRowId, body: ResearcherGrant, _: AdminUser, db: SessionDep
) -> ResearcherOut:
    """Grant or withdraw the researcher role of a registered user (admins only)."""
    target = db.get(User, user_id)
    if target is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such user")
    if target.role is Role.ADMIN or target.kind is UserKind.GUEST:
        raise HTTPException(
            status.HTTP_409_CONFLICT, "only a registered demonstrator can be made a researcher"
        )
    target.role = Role.RESEARCHER if body.researcher else Role.DEMONSTRATOR
    db.commit()
    return ResearcherOut(user_id=target.id, username=target.username, role=target.role.value)


@router.get("/{study_id}")
def get_study(study_id: PathRowId, user: StudyManager, db: SessionDep) -> StudyOut:
    return study_out(managed_study(db, user, study_id))


@router.patch("/{study_id}")
def edit_study(
    study_id: PathRowId,
    body: StudyUpdate,
    user: StudyManager,
    db: SessionDep,
    settings: SettingsDep,
    clock: ClockDep,
) -> StudyOut:
    """Change the fields given. Conditions and what shapes a trial change only in a
    draft (409 once it has opened: participants played them)."""
    study = managed_study(db, user, study_id)
    given = body.model_dump(exclude_unset=True)
    if study.state is not StudyState.DRAFT and (late := sorted(set(given) & set(DRAFT_ONLY))):
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"only a draft study's {', '.join(late)} can change"
        )
    conditions = given.pop("conditions", None)
    if conditions is None and "conditions" in body.model_fields_set:
        raise unprocessable("conditions cannot be null: leave it out to keep them", "conditions")
    for name, value in given.items():
        if name == "completion_codes" and value is None:
            raise unprocessable("a study needs completion codes", name)
        if value is None and name not in CLEARABLE:
            raise unprocessable(f"{name} cannot be null: leave it out to keep it", name)
        setattr(study, name, value)
    if study.platform != "aibo":
        study.task = None
    _check_window(study)
    if conditions is not None:
        assert body.conditions is not None
        rows = _conditions(db, user, study, body.conditions, settings)
        study.conditions.clear()
        db.flush()
        study.conditions.extend(rows)
    study.updated_at = clock()
    _commit_unique_slug(db)
    db.refresh(study)
    return study_out(study)


@router.post("/{study_id}/state")
def change_state(
    study_id: PathRowId, body: StudyStateChange, user: StudyManager, db: SessionDep, clock: ClockDep
) -> StudyOut:
    """draft → open ⇄ paused → closed."""
    study = managed_study(db, user, study_id)
    new = StudyState(body.state)
    try:
        check_study_transition(study.state, new)
    except TransitionError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    study.state = new
    study.updated_at = clock()
    db.commit()
    return study_out(study)


@router.get("/{study_id}/counts")
def study_counts(
    study_id: PathRowId, user: StudyManager, db: SessionDep, clock: ClockDep
) -> StudyCounts:
    """Participants per condition and status, and each condition's balance count."""
    study = managed_study(db, user, study_id)
    rows = reports.counts(db, study, clock())
    totals = {s.value: sum(r["by_status"][s.value] for r in rows) for s in ParticipantStatus}
    return StudyCounts(study_id=study.id, state=study.state.value, conditions=rows, totals=totals)  # type: ignore[arg-type]


@router.get("/{study_id}/timeline")
def study_timeline(study_id: PathRowId, user: StudyManager, db: SessionDep) -> list[TimelinePoint]:
    """Arrivals and completions so far, one point at each (for the plot)."""
    return [TimelinePoint(**p) for p in reports.timeline(db, managed_study(db, user, study_id))]


def _row(
    db: Session,
    f: reports.ParticipantFigures,
    registry: SessionRegistry,
    reliability: dict[int, study_reliability.Judgement] | None = None,
) -> ParticipantRow:
    p = f.participant
    judged = (reliability or {}).get(p.id)
    current = journey.unfinished_trial(p)
    sid = None
    if current is not None and current.session_id is not None:
        row = db.get(PlaySession, current.session_id)
        sid = row.public_id if row is not None and registry.get(row.public_id) else None
    return ParticipantRow(
        id=p.id,
        platform=p.platform,
        platform_pid=p.platform_pid,
        platform_study=p.platform_study,
        platform_session=p.platform_session,
        condition_id=p.condition_id,
        condition=f.condition,
        status=p.status.value,
        current_trial=p.current_trial,
        trials_played=f.trials_played,
        trials_counted=p.trials_counted,
        active_share=f.active_share,
        lag_p50=f.lag_p50,
        reliability=None if judged is None else judged.reliability,
        reliability_frames=None if judged is None else judged.frames,
        flags=f.flags,
        device=p.device,
        arrived_at=p.arrived_at,
        last_seen_at=p.last_seen_at,
        completed_at=p.completed_at,
        completion_code=p.completion_code,
        session_id=sid,
    )


@router.get("/{study_id}/participants")
def participants(
    study_id: PathRowId,
    user: StudyManager,
    db: SessionDep,
    registry: RegistryDep,
    status_: Annotated[ParticipantStatus | None, Query(alias="status")] = None,
    condition_id: Annotated[int | None, Query(ge=1, le=2**63 - 1)] = None,
    q: Annotated[str | None, Query(max_length=128, description="part of a platform id")] = None,
    sort: Literal[
        "id", "arrived_at", "last_seen_at", "status", "trials_counted", "platform_pid", "condition"
    ] = "id",
    order: Literal["asc", "desc"] = "asc",
    limit: int = Query(50, ge=1, le=200),
    offset: Offset = 0,
) -> ParticipantPage:
    """One page of the participant table."""
    study = managed_study(db, user, study_id)
    total, page = reports.participant_page(
        db,
        study,
        status=status_,
        condition_id=condition_id,
        search=q,
        sort=sort,
        descending=order == "desc",
        limit=limit,
        offset=offset,
    )
    judged = study_reliability.cached_estimate(db, study)
    return ParticipantPage(
        total=total,
        limit=limit,
        offset=offset,
        items=[_row(db, f, registry, judged) for f in page],
    )


def _participant(db: Session, study: Study, participant_id: int) -> Participant:
    p = db.get(Participant, participant_id)
    if p is None or p.study_id != study.id:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such participant in this study")
    return p


def _live_trial_session(db: Session, p: Participant) -> str | None:
    current = journey.unfinished_trial(p)
    if current is None or current.session_id is None:
        return None
    row = db.get(PlaySession, current.session_id)
    return None if row is None else row.public_id


@router.get("/{study_id}/participants/{participant_id}/live")
def watch_participant(
    study_id: PathRowId,
    participant_id: PathRowId,
    user: StudyManager,
    db: SessionDep,
    registry: RegistryDep,
) -> LiveTrial:
    """The participant's live trial, read-only (poll it to watch): the newest frame they
    were shown, the time left, how many pages of theirs are connected."""
    p = _participant(db, managed_study(db, user, study_id), participant_id)
    current = journey.unfinished_trial(p)
    sid = _live_trial_session(db, p)
    live = None if sid is None else registry.get(sid)
    row_id = None if current is None else current.session_id
    snap = None
    if live is None and sid is not None and row_id is not None:
        snap = load_snapshot(db, row_id)  # the trial ticks in another process (a shard)
    state, time_left, clients, frame, age = None, None, 0, None, None
    if snap is not None:
        st = snap.status
        state, time_left, frame = st.get("state"), st.get("time_left"), snap.frame
        clients = int(st.get("clients") or 0)
        age = snapshot_age_seconds(snap)
    elif live is not None:
        state, time_left, clients, frame = (
            live.state.value, live.time_left, live.clients, live.last_frame,
        )  # fmt: skip
    return LiveTrial(
        participant_id=p.id,
        trial_index=None if current is None else current.index,
        practice=None if current is None else current.practice,
        session_id=sid,
        state=state,
        time_left=time_left,
        clients=clients,
        frame=Frame.model_validate_json(frame) if frame else None,
        age_seconds=age,
    )


class TrialLearner(LearnerInternals):
    """A participant's learner: ``kind``, its ``introspect()`` figures and where it is."""

    live: bool = Field(description="the live trial's learner; false: the one saved last")
    trial_index: int | None = None
    policy_id: int | None = Field(None, description="the saved learner's policy (not live)")


@router.get("/{study_id}/trial-learners")
def study_trial_learners(
    study_id: PathRowId, user: StudyManager, db: SessionDep
) -> TrialLearnersOut:
    """How many learners the study's trials saved, and their size."""
    study = managed_study(db, user, study_id)
    return _trial_learners_out(study, trial_learners.totals(db, study))


@router.delete("/{study_id}/trial-learners")
def delete_study_trial_learners(
    study_id: PathRowId, user: StudyManager, db: SessionDep
) -> TrialLearnersOut:
    """Delete the learners the study's trials saved, but those a condition starts from, a
    crowd version or a shootout holds; what was deleted. Trials, samples and sessions stay;
    a trial still being played saves its learner at its end unless the study keeps none."""
    study = managed_study(db, user, study_id)
    return _trial_learners_out(study, trial_learners.delete_unused(db, study))


def _trial_learners_out(study: Study, t: trial_learners.TrialLearnerTotals) -> TrialLearnersOut:
    return TrialLearnersOut(
        count=t.count, bytes=t.bytes, in_use=t.in_use, keep_trial_learners=study.keep_trial_learners
    )


def _saved_trial_learner(db: Session, participant_id: int) -> TrialLearner | None:
    """The learner of the participant's newest trial that saved one (at its end), read
    back from its policy; None if no trial has."""
    row = db.execute(
        select(Policy, ParticipantTrial.index)
        .join(ParticipantTrial, ParticipantTrial.session_id == Policy.session_id)
        .where(ParticipantTrial.participant_id == participant_id)
        .order_by(Policy.id.desc())
        .limit(1)
    ).first()
    if row is None:
        return None
    policy, index = row
    info = learner_from_bytes(policy.snapshot).introspect()
    return TrialLearner(
        **{"kind": policy.kind, **info}, live=False, trial_index=index, policy_id=policy.id
    )


@router.get("/{study_id}/participants/{participant_id}/learner")
async def participant_learner(
    study_id: PathRowId,
    participant_id: PathRowId,
    user: StudyManager,
    db: SessionDep,
    registry: RegistryDep,
) -> TrialLearner:
    """The learner of the participant's live trial, as ``GET /api/sessions/{id}/learner``
    shows it to a session's owner (its experts; the temporal ROGER's consolidations);
    otherwise (between trials, after the last, or while the live trial ticks in another
    process) the one their newest trial saved at its end (a real trial that learned
    something saves it, unless the study keeps none); 409 when there is neither."""

    def find() -> tuple[int, str | None, int | None, bool]:
        study = managed_study(db, user, study_id)
        p = _participant(db, study, participant_id)
        current = journey.unfinished_trial(p)
        index = None if current is None else current.index
        return p.id, _live_trial_session(db, p), index, study.keep_trial_learners

    pid, sid, index, keeps = await run_in_threadpool(find)
    live = None if sid is None else registry.get(sid)
    if live is not None and live.state is not SessionState.ENDED:
        got = await learner_internals_of(live)
        return TrialLearner(**got.model_dump(), live=True, trial_index=index)
    kept = await run_in_threadpool(_saved_trial_learner, db, pid)
    if kept is not None:
        return kept
    raise HTTPException(
        status.HTTP_409_CONFLICT,
        "no live trial of this participant here, and no learner kept"
        + ("" if keeps else " (the study keeps no trial learners)"),
    )


async def _end_live(
    request: Request, registry: SessionRegistry, user: User, study_id: int, participant_id: int,
    now: datetime, exclude_reason: str | None,
) -> ParticipantRow:  # fmt: skip
    make = request.app.state.sessionmaker

    def find() -> int | None:
        with make() as db:
            study = managed_study(db, user, study_id)
            p = _participant(db, study, participant_id)
            if exclude_reason is not None:
                journey.exclude(db, p, exclude_reason, now)
            current = journey.unfinished_trial(p)
            return None if current is None else current.id

    trial_id = await run_in_threadpool(find)
    if trial_id is not None:
        await finish_trial(make, registry, trial_id, now, reason="ended by the researcher")

    def finish() -> ParticipantRow:
        with make() as db:
            study = managed_study(db, user, study_id)
            p = _participant(db, study, participant_id)
            names = {c.id: c.name for c in study.conditions}
            return _row(db, reports._figures(db, p, names), registry)

    return await run_in_threadpool(finish)


@router.post("/{study_id}/participants/{participant_id}/exclude")
async def exclude_participant(
    study_id: PathRowId,
    participant_id: PathRowId,
    body: ExcludeBody,
    request: Request,
    user: StudyManager,
    registry: RegistryDep,
    clock: ClockDep,
) -> ParticipantRow:
    """Exclude a participant: their data stays, flagged, and leaves the exports unless
    asked for; a live trial of theirs ends."""
    return await _end_live(request, registry, user, study_id, participant_id, clock(), body.reason)


@router.post("/{study_id}/participants/{participant_id}/end-session")
async def end_participant_session(
    study_id: PathRowId,
    participant_id: PathRowId,
    request: Request,
    user: StudyManager,
    registry: RegistryDep,
    clock: ClockDep,
) -> ParticipantRow:
    """End the participant's live trial (its outcome is recorded as it stands)."""
    return await _end_live(request, registry, user, study_id, participant_id, clock(), None)


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(v: Any) -> Any:
    """A value as a CSV cell: times in ISO 8601 UTC, and text that a spreadsheet would run
    as a formula (a hostile platform id such as ``=HYPERLINK(…)``) prefixed with ``'``."""
    if v is None:
        return ""
    if isinstance(v, datetime):
        return as_utc(v).isoformat().replace("+00:00", "Z")
    if isinstance(v, str) and v.startswith(FORMULA_START):
        return "'" + v
    return v


def _csv(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([csv_cell(v) for v in r])
    return buf.getvalue()


def _download(text: str, name: str) -> StreamingResponse:
    return StreamingResponse(
        iter([text]),
        media_type="text/csv; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )


@router.get(
    "/{study_id}/participants.csv",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/csv": {}}}},
)
def participants_csv(
    study_id: PathRowId, user: StudyManager, db: SessionDep, include_excluded: bool = False
) -> StreamingResponse:
    """Every participant (excluded ones only with ``include_excluded``)."""
    study = managed_study(db, user, study_id)
    judged = study_reliability.cached_estimate(db, study)
    rows = reports.participant_rows(db, study, include_excluded, judged)
    text = _csv(reports.PARTICIPANT_COLUMNS, rows)
    return _download(text, f"{study.slug}-participants.csv")


@router.get(
    "/{study_id}/answers.csv",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/csv": {}}}},
)
def answers_csv(
    study_id: PathRowId, user: StudyManager, db: SessionDep, include_excluded: bool = False
) -> StreamingResponse:
    """Every questionnaire answer, one row an item."""
    study = managed_study(db, user, study_id)
    text = _csv(reports.ANSWER_COLUMNS, reports.answer_rows(db, study, include_excluded))
    return _download(text, f"{study.slug}-answers.csv")


# -- the study dataset (LeRobotDataset v3, Parquet or CSV), a background job ------------------
class ExportCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["lerobot", "parquet", "csv"] = Field(
        "lerobot",
        description="lerobot: a zipped LeRobotDataset v3; parquet / csv: every frame in one file",
    )
    include_excluded: bool = False


class ExportOut(BaseModel):
    id: int
    study_id: int
    format: Literal["lerobot", "parquet", "csv"]
    include_excluded: bool
    state: Literal["running", "done", "error"]
    done: int = Field(description="frames written")
    total: int = Field(description="frames to write")
    progress: float = Field(description="0 .. 1")
    bytes: int | None = Field(description="the zip's size once done")
    episodes: int | None
    frames: int | None
    error: str | None
    started_at: float
    finished_at: float | None


def _exports(request: Request) -> StudyExportRunner:
    return request.app.state.study_exports  # made by the app's lifespan


def _export_job(request: Request, study: Study, export_id: int) -> ExportJob:
    job = _exports(request).get(export_id)
    if job is None or job.study_id != study.id:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such export")
    return job


@router.post("/{study_id}/exports", status_code=status.HTTP_202_ACCEPTED)
def start_export(
    study_id: PathRowId, body: ExportCreate, request: Request, user: StudyManager, db: SessionDep
) -> ExportOut:
    """Start writing the study's dataset in the background: ``lerobot`` (a zipped
    LeRobotDataset v3, ``backend/studies/dataset.py``), ``parquet`` or ``csv`` (every frame
    in one file, ``backend/studies/table_export.py``); poll the job, download it when done.
    409 while another export runs."""
    study = managed_study(db, user, study_id)
    try:
        job = _exports(request).start(
            study.id, include_excluded=body.include_excluded, fmt=body.format
        )
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return ExportOut(**_exports(request).view(job))


@router.get("/{study_id}/exports")
def list_exports(
    study_id: PathRowId, request: Request, user: StudyManager, db: SessionDep
) -> list[ExportOut]:
    study = managed_study(db, user, study_id)
    return [ExportOut(**j) for j in _exports(request).list(study.id)]


@router.get("/{study_id}/exports/{export_id}")
def get_export(
    study_id: PathRowId, export_id: PathRowId, request: Request, user: StudyManager, db: SessionDep
) -> ExportOut:
    study = managed_study(db, user, study_id)
    return ExportOut(**_exports(request).view(_export_job(request, study, export_id)))


@router.get(
    "/{study_id}/exports/{export_id}/download",
    response_class=FileResponse,
    responses={200: {"content": {t: {} for t in MEDIA_TYPES.values()}}},
)
def download_export(
    study_id: PathRowId, export_id: PathRowId, request: Request, user: StudyManager, db: SessionDep
) -> FileResponse:
    """The dataset: a zip whose root is the dataset's root (``lerobot``), or the Parquet
    or CSV file; 409 until the job is done."""
    study = managed_study(db, user, study_id)
    job = _export_job(request, study, export_id)
    if job.state != "done" or job.path is None or not job.path.is_file():
        raise HTTPException(status.HTTP_409_CONFLICT, f"the export is {job.state}")
    return FileResponse(
        job.path,
        media_type=MEDIA_TYPES[job.format],
        filename=f"{study.slug}-{SUFFIXES[job.format]}",
    )
