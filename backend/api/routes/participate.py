"""The participant's side of a crowd study (public): enter by the study link, consent,
play the practice trial and the trials, answer the questionnaire, get the completion code.

``POST /api/participate/{slug}`` takes the link's query parameters (Prolific's
``PROLIFIC_PID``/``STUDY_ID``/``SESSION_ID``, MTurk's ``workerId``/``assignmentId``/
``hitId``/``turkSubmitTo``, or none) and answers with a bearer token of a guest account
made for the participant; a returning participant (the same token, or the same platform
id) resumes where they left off and is never assigned twice; a finished participant cannot
play again. Every other route takes that token and reaches only its own assignment.

Each trial is a live session of the participant's condition (``POST …/trials`` makes it;
join ``/ws/sessions/{id}`` with the token). The trial ends at ``POST …/trials/{index}/end``,
or by itself when the page asks for its state after the time is up or after too long
without input. A participant has one live session at a time.

What a participant cannot do now (study closed, paused, full; a step that does not fit)
is answered with a :class:`~backend.api.study_schemas.Refusal` body: a sentence, a reason
and, when known, ``retry_after`` seconds (also the ``Retry-After`` header).

Database work runs in the thread pool (sync routes, or ``run_in_threadpool`` from the
async ones that talk to the session registry).
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from backend.api import accounts
from backend.api.deps import (
    RegistryDep,
    SessionDep,
    SettingsDep,
    client_address,
    stick_to_replica,
)
from backend.api.errors import unprocessable
from backend.api.study_deps import (
    REFUSALS,
    ClockDep,
    ParticipantDep,
    RefusalRoute,
    study_by_slug,
)
from backend.api.study_schemas import (
    AssignmentView,
    CompletionView,
    ConsentBody,
    ConsentOut,
    EntryBody,
    EntryOut,
    HeartbeatBody,
    MturkSubmit,
    PublicStudy,
    QuestionnaireBody,
    TrialView,
)
from backend.core.config import Settings
from backend.core.security import TokenError
from backend.crowd.scope import study_scope_key
from backend.crowd.versions import current_version
from backend.sessions.live import LiveSession
from backend.sessions.registry import AdmissionError, SessionRegistry
from backend.sim.task import TASKS, get_task
from backend.storage.end_requests import request_end
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    PlaySession,
    Policy,
    SessionState,
    StartPolicy,
    Study,
    StudyCondition,
    User,
)
from backend.studies import journey
from backend.studies.assignment import assign
from backend.studies.completion import Idle, idle_verdict
from backend.studies.entry import EntryError, mturk_submit_url, parse_entry
from backend.studies.lifecycle import StudyRefusalError, check_accepting
from backend.studies.trials import plan_trial, trial_spec

# A participant's trials are live sessions of the process that started them: the cookie
# keeps the participant's requests there behind the proxy (docs/scaling.md).
router = APIRouter(
    prefix="/api/participate",
    tags=["participate"],
    route_class=RefusalRoute,
    responses=REFUSALS,
    dependencies=[Depends(stick_to_replica)],
)
_bearer = HTTPBearer(auto_error=False)
log = logging.getLogger(__name__)
P = ParticipantStatus


# -- views ---------------------------------------------------------------------------------
def public_study(study: Study, now: datetime, settings: Settings) -> PublicStudy:
    try:
        check_accepting(study, now, settings.study_paused_retry_seconds)
        accepting = True
    except StudyRefusalError:
        accepting = False
    return PublicStudy(
        slug=study.slug,
        title=study.title,
        description=study.description,
        expected_minutes=study.expected_minutes,
        platform=study.platform,
        task_title=get_task(study.task).title if study.task in TASKS else None,
        goal=get_task(study.task).description if study.task in TASKS else None,
        accepting=accepting,
        trials=study.trials_per_participant,
        trial_seconds=study.trial_seconds,
        practice=study.practice,
        practice_seconds=study.practice_seconds,
        consent_md=study.consent_md,
        instructions_md=study.instructions_md,
        questionnaire=study.questionnaire,  # type: ignore[arg-type]
    )


def completion_view(p: Participant, study: Study, code: str) -> CompletionView:
    """The code, the study's redirect with it, and for an MTurk worker the HIT's submit
    form (only to MTurk's own hosts: ``turkSubmitTo`` is the link's, not to be trusted)."""
    submit = None
    target = mturk_submit_url(p.submit_to)
    if p.platform == "mturk" and target is not None and p.platform_session:
        submit = MturkSubmit(action=target, assignment_id=p.platform_session)
    return CompletionView(
        code=code,
        redirect_url=journey.redirect_url(study.completion_redirect, code),
        mturk_submit=submit,
    )


def _public_id(db: Session, trial: ParticipantTrial) -> str | None:
    if trial.session_id is None:
        return None
    row = db.get(PlaySession, trial.session_id)
    return None if row is None else row.public_id


def trial_view(
    db: Session, trial: ParticipantTrial, registry: SessionRegistry, settings: Settings
) -> TrialView:
    sid = _public_id(db, trial)
    live = None if sid is None or trial.ended_at is not None else registry.get(sid)
    if live is not None and live.state is SessionState.ENDED:
        live = None
    nudge = False
    if live is not None:
        nudge = idle_seconds(live) >= settings.study_idle_nudge_seconds
    return TrialView(
        index=trial.index,
        practice=trial.practice,
        seconds=trial.trial_ticks / settings.tick_hz,
        session_id=sid if trial.ended_at is None else None,
        websocket=f"/ws/sessions/{sid}" if sid and trial.ended_at is None else None,
        live=live is not None,
        time_left=None if live is None else live.time_left,
        nudge=nudge,
        started_at=trial.started_at,
        ended_at=trial.ended_at,
        active_share=trial.active_share,
        counted=trial.counted,
        inactive=trial.inactive,
        score=trial.score,
        success=trial.success,
    )


def _next_step(p: Participant, study: Study, prog: journey.Progress, current: bool) -> str:
    if p.status is P.DECLINED:
        return "declined"
    if p.status is P.COMPLETED:
        return "done"
    if p.status in (P.EXCLUDED, P.ABANDONED):
        return "ended"
    if p.status is P.ARRIVED:
        return "consent"
    if current:
        return "practice" if p.status is P.PRACTISING else "trial"
    if study.practice and not any(t.practice for t in p.trials):
        return "practice"
    if prog.trials_counted < prog.trials_needed and prog.trials_left > 0:
        return "trial"
    if prog.trials_counted < prog.trials_needed:
        return "ended"  # no trials left and too few counted: the rules cannot be met now
    if (
        prog.questionnaire_needed
        and not prog.questionnaire_done
        and prog.trials_counted >= prog.trials_needed
    ):
        return "questionnaire"
    return "complete"


def assignment_view(
    db: Session,
    p: Participant,
    study: Study,
    registry: SessionRegistry,
    settings: Settings,
    now: datetime,
) -> AssignmentView:
    db.refresh(p)
    prog = journey.progress_of(db, p, study)
    cond = db.get(StudyCondition, p.condition_id)
    views = [trial_view(db, t, registry, settings) for t in p.trials]
    current = next((v for v in views if v.ended_at is None), None)
    completion = None
    if p.status is P.COMPLETED and p.completion_code:
        completion = completion_view(p, study, p.completion_code)
    elif p.status is P.DECLINED and (declined := (study.completion_codes or {}).get("declined")):
        # a reload of the declined page shows the same code (the state is the server's)
        completion = completion_view(p, study, declined)
    detail = journey.FINAL_SENTENCES.get(p.status, prog.detail)
    return AssignmentView(
        study=public_study(study, now, settings),
        status=p.status.value,
        next_step=_next_step(p, study, prog, current is not None),  # type: ignore[arg-type]
        detail=detail,
        trial_k=p.current_trial if p.status is P.TRIAL else 0,
        trials_needed=prog.trials_needed,
        trials_counted=prog.trials_counted,
        trials_left=prog.trials_left,
        helper_available=bool(cond and cond.hgc_offered),
        questionnaire_needed=prog.questionnaire_needed,
        questionnaire_done=prog.questionnaire_done,
        current=current,
        trials=views,
        completion=completion,
    )


def idle_seconds(live: LiveSession) -> float:
    """Seconds since the participant's newest input in a live trial (from the trial's
    start if none yet), on the session's own tick clock; 0 while the human-gated helper
    they switched on is driving."""
    if live.hgc is not None and live.hgc.enabled:
        return 0.0
    since = live.loop.frame - (live.last_input_tick or 0)
    return max(0, since) / live.tick_hz


def trial_time_up(live: LiveSession) -> bool:
    """Whether a live trial's time is up: the session's first episode (the trial) has
    used its ticks (the session has stopped, or is about to: ``stop_at_time_up``)."""
    return live.time_left <= 0


def _load(db: Session, ref_pid: int) -> tuple[Participant, Study]:
    p = db.get(Participant, ref_pid)
    assert p is not None
    study = db.get(Study, p.study_id)
    assert study is not None
    return p, study


def _sessions(request: Request) -> sessionmaker[Session]:
    return request.app.state.sessionmaker


# -- routes --------------------------------------------------------------------------------
@router.get("/{slug}")
def study_info(slug: str, db: SessionDep, settings: SettingsDep, clock: ClockDep) -> PublicStudy:
    """What the landing page shows: the study's title, description, length, texts."""
    return public_study(study_by_slug(db, slug), clock(), settings)


@router.post("/{slug}")
def enter(
    slug: str,
    body: EntryBody,
    request: Request,
    db: SessionDep,
    settings: SettingsDep,
    registry: RegistryDep,
    clock: ClockDep,
    creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> EntryOut:
    """Enter the study from its link (module docstring). A returning participant sends
    the token they were given (or comes back with the same platform id) and resumes."""
    now = clock()
    study = study_by_slug(db, slug)
    try:
        entry = parse_entry(body.params, study.entry_params or [])
    except EntryError as exc:
        raise unprocessable(str(exc), "params", exc.param) from None
    if entry.preview:
        return EntryOut(
            preview=True,
            resumed=False,
            token=None,
            study=public_study(study, now, settings),
            assignment=None,
        )
    mine = None
    if creds is not None:
        try:
            user = accounts.user_for_token(db, creds.credentials, settings)
            mine = journey.participant_of(db, slug, user.id)
        except TokenError:
            mine = None  # a stale token: enter as anyone would
    # A link naming someone else (a shared or lab browser that kept the last person's
    # token) is that person's entry, not a resume of the token's participant.
    if (
        mine is not None
        and entry.pid is not None
        and (mine[0].platform, mine[0].platform_pid) != (entry.platform, entry.pid)
    ):
        mine = None
    if mine is not None:
        p, resumed = mine[0], True
    else:
        known = entry.pid is not None and db.scalar(
            select(Participant.id).where(
                Participant.study_id == study.id,
                Participant.platform == entry.platform,
                Participant.platform_pid == entry.pid,
            )
        )
        if not known:
            refusal = request.app.state.rate_limits.guest(client_address(request))
            if refusal is not None:
                raise HTTPException(
                    status.HTTP_429_TOO_MANY_REQUESTS,
                    refusal.message,
                    {"Retry-After": str(refusal.retry_after)},
                )
        a = assign(_sessions(request), study.id, entry, now, settings.study_paused_retry_seconds)
        p = db.get(Participant, a.participant_id, populate_existing=True)
        assert p is not None
        resumed = a.resumed
    journey.touch(db, p, now, body.device)
    user_row = db.get(User, p.user_id)
    assert user_row is not None
    return EntryOut(
        preview=False,
        resumed=resumed,
        token=accounts.issue_token(user_row, settings),
        study=public_study(study, now, settings),
        assignment=assignment_view(db, p, study, registry, settings, now),
    )


@router.get("/{slug}/me")
def my_assignment(
    ref: ParticipantDep,
    db: SessionDep,
    settings: SettingsDep,
    registry: RegistryDep,
    clock: ClockDep,
) -> AssignmentView:
    """My assignment: status, the next step, my trials (a sign of life, too)."""
    p, study = _load(db, ref.participant_id)
    journey.touch(db, p, clock())
    return assignment_view(db, p, study, registry, settings, clock())


@router.post("/{slug}/heartbeat")
def heartbeat(
    body: HeartbeatBody,
    ref: ParticipantDep,
    db: SessionDep,
    settings: SettingsDep,
    registry: RegistryDep,
    clock: ClockDep,
) -> AssignmentView:
    """A sign of life (the page sends one every half minute or so; an assignment with
    none for the study's ``abandon_after_seconds`` frees its slot)."""
    p, study = _load(db, ref.participant_id)
    journey.touch(db, p, clock(), body.device)
    return assignment_view(db, p, study, registry, settings, clock())


@router.post("/{slug}/consent")
def give_consent(
    body: ConsentBody,
    ref: ParticipantDep,
    db: SessionDep,
    settings: SettingsDep,
    registry: RegistryDep,
    clock: ClockDep,
) -> ConsentOut:
    """Accept or decline. Declining ends the participation (recorded); a study with a
    ``declined`` code gives it, with the redirect."""
    p, study = _load(db, ref.participant_id)
    journey.consent(db, p, body.accept, clock())
    code = (study.completion_codes or {}).get("declined")
    completion = None
    if not body.accept and code:
        completion = completion_view(p, study, code)
    return ConsentOut(
        assignment=assignment_view(db, p, study, registry, settings, clock()),
        completion=completion,
    )


def _reserve(
    make: sessionmaker[Session], pid: int, now: datetime, tick_hz: int
) -> tuple[int, bool, str | None]:
    """Reserve the next trial (or find the unfinished one): its id, whether it is new,
    and the public id of its session if it has one."""
    with make() as db:
        p, study = _load(db, pid)
        trial, new = journey.reserve_trial(db, p, study, now, tick_hz)
        return trial.id, new, _public_id(db, trial)


def _trial_inputs(make: sessionmaker[Session], trial_id: int, hold: int | None):
    """What ``registry.create`` needs for a trial: spec, policy snapshot and id, owner."""
    with make() as db:
        trial = db.get(ParticipantTrial, trial_id)
        assert trial is not None
        p, study = _load(db, trial.participant_id)
        cond = db.get(StudyCondition, p.condition_id)
        assert cond is not None
        plan = plan_trial(study, p.id, trial.index)
        snapshot = policy_id = None
        kind = params = None
        policy = None
        if cond.start_policy is StartPolicy.POLICY and cond.start_policy_id is not None:
            policy = db.get(Policy, cond.start_policy_id)
        elif cond.start_policy is StartPolicy.CROWD:
            # the study's current crowd policy (docs/crowd.md); none yet: a fresh learner
            current = current_version(db, study_scope_key(study.id))
            policy = None if current is None else db.get(Policy, current.policy_id)
        if policy is not None:
            snapshot, policy_id = policy.snapshot, policy.id
            kind, params = policy.kind, dict(policy.params)
        spec = trial_spec(
            study, cond, plan, learner_kind=kind, learner_params=params, hold_max_age=hold
        )
        return spec, snapshot, policy_id, p.user_id


def _attach_session(make: sessionmaker[Session], trial_id: int, session_db_id: int) -> None:
    with make() as db:
        trial = db.get(ParticipantTrial, trial_id)
        assert trial is not None
        trial.session_id = session_db_id
        db.commit()


def _drop_trial(make: sessionmaker[Session], trial_id: int, pid: int) -> None:
    with make() as db:
        trial = db.get(ParticipantTrial, trial_id)
        if trial is not None:
            db.delete(trial)
        p = db.get(Participant, pid)
        if p is not None:
            earlier = [t for t in p.trials if t.id != trial_id]
            p.current_trial = max((t.index for t in earlier), default=0)
            if not earlier:
                p.status = P.CONSENTED
            elif p.status is P.TRIAL and all(t.practice for t in earlier):
                p.status = P.PRACTISING
        db.commit()


def _participant_lock(request: Request, pid: int) -> asyncio.Lock:
    locks: dict[int, asyncio.Lock] = request.app.state.__dict__.setdefault("study_locks", {})
    if len(locks) > 10_000:  # bounded: forget the idle ones
        for k in [k for k, v in locks.items() if not v.locked()]:
            del locks[k]
    return locks.setdefault(pid, asyncio.Lock())


REMOTE_END_WAIT_S = 5.0
"""How long a process that asked another to end a trial's session waits for that process to
record the outcome before recording it itself (without the score only the session has)."""


async def finish_trial(
    make: sessionmaker[Session],
    registry: SessionRegistry,
    trial_id: int,
    now: datetime,
    *,
    inactive: bool = False,
    reason: str = "trial over",
) -> None:
    """End a trial's live session (if still live) and record its outcome.

    Where the trial's session ticks in another process (a shard, when this is the API
    process or another replica), that process is asked to end it
    (:mod:`backend.storage.end_requests`) and records the outcome with the session's score
    (:func:`end_requested_session`); if it has not within :data:`REMOTE_END_WAIT_S` (it is
    gone), the outcome is recorded here, without a score."""

    def session_of() -> tuple[str | None, dict[str, Any]]:
        with make() as db:
            trial = db.get(ParticipantTrial, trial_id)
            if trial is None or trial.ended_at is not None:
                return None, {}
            _, study = _load(db, trial.participant_id)
            where = {
                "study_id": study.id,
                "participant_id": trial.participant_id,
                "trial_index": trial.index,
            }
            return _public_id(db, trial), where

    sid, where = await run_in_threadpool(session_of)
    score = None
    if sid is not None:
        live = registry.get(sid)
        if live is not None:
            # What the participant taught is kept (the study's researcher reads it after
            # the trial, an admin can field-test it); a practice learns nothing.
            learned = live.spec.learning and live.loop.learner.n_seen_ > 0
            await registry.end(
                sid,
                reason=reason,
                save_policy=learned,
                policy_name=(
                    f"study {where['study_id']} participant {where['participant_id']} "
                    f"trial {where['trial_index']}"
                ),
                policy_meta=where,
            )
            # the trial is the session's first episode (it stops at its time up)
            score = live.episode_scores.get(0) if live.spec.platform == "aibo" else None
        elif registry.replica_id and await run_in_threadpool(_ask_to_end, make, sid, reason):
            if await _trial_ended_within(make, trial_id, REMOTE_END_WAIT_S):
                return
            log.warning("trial %d: session %s did not end when asked; recorded here", trial_id, sid)
        else:
            await registry.flush()

    def record() -> None:
        with make() as db:
            trial = db.get(ParticipantTrial, trial_id)
            if trial is None:
                return
            _, study = _load(db, trial.participant_id)
            journey.record_outcome(
                db,
                trial,
                study,
                now,
                score=None if score is None else int(score),
                inactive=inactive,
            )

    await run_in_threadpool(record)


def _ask_to_end(make: sessionmaker[Session], public_id: str, reason: str) -> bool:
    with make() as db:
        return request_end(db, public_id, reason)


async def _trial_ended_within(make: sessionmaker[Session], trial_id: int, seconds: float) -> bool:
    def ended() -> bool:
        with make() as db:
            trial = db.get(ParticipantTrial, trial_id)
            return trial is None or trial.ended_at is not None

    deadline = asyncio.get_running_loop().time() + seconds
    while not await run_in_threadpool(ended):
        if asyncio.get_running_loop().time() >= deadline:
            return False
        await asyncio.sleep(0.1)
    return True


async def end_requested_session(
    make: sessionmaker[Session], registry: SessionRegistry, public_id: str, reason: str
) -> None:
    """End a live session that another process asked to end (the registry's
    ``on_end_request``): a study trial's session through :func:`finish_trial`, so its
    outcome is recorded with the session's score; any other session plainly."""

    def trial_of() -> int | None:
        with make() as db:
            return db.scalar(
                select(ParticipantTrial.id)
                .join(PlaySession, ParticipantTrial.session_id == PlaySession.id)
                .where(PlaySession.public_id == public_id, ParticipantTrial.ended_at.is_(None))
            )

    trial_id = await run_in_threadpool(trial_of)
    if trial_id is None:
        await registry.end(public_id, reason=reason)
    else:
        await finish_trial(make, registry, trial_id, datetime.now(UTC), reason=reason)


async def _start(
    kind: str,
    ref: ParticipantDep,
    request: Request,
    registry: SessionRegistry,
    settings: Settings,
    clock: ClockDep,
) -> TrialView:
    make = _sessions(request)
    async with _participant_lock(request, ref.participant_id):
        for _ in range(2):
            trial_id, new, sid = await run_in_threadpool(
                _reserve, make, ref.participant_id, clock(), settings.tick_hz
            )
            if new:
                break
            live = None if sid is None else registry.get(sid)
            if live is not None and live.state is not SessionState.ENDED:
                return await run_in_threadpool(_view_of, make, trial_id, registry, settings)
            # its session is gone (ended idle, a restart): close it and reserve the next
            await finish_trial(make, registry, trial_id, clock())
        else:
            raise StudyRefusalError("conflict", "That trial could not be started; try again.")
        spec, snapshot, policy_id, user_id = await run_in_threadpool(
            _trial_inputs, make, trial_id, settings.hold_max_age_ticks
        )
        want_practice = kind == "practice"
        if spec.learning == want_practice:  # asked for the other kind of trial
            await run_in_threadpool(_drop_trial, make, trial_id, ref.participant_id)
            raise StudyRefusalError(
                "conflict",
                "Please play the practice trial first."
                if not want_practice
                else "The practice trial is done (or this study has none).",
            )
        try:
            spec.check()
            # No per-account limit: the study plays one trial at a time per participant
            # (the lock above); the server's capacity applies as to every session.
            live = await registry.create(spec, user_id, snapshot, policy_id, account=None)
            live.blind = True  # before anyone joins: the welcome hides learner, τ and task
        except AdmissionError as exc:
            await run_in_threadpool(_drop_trial, make, trial_id, ref.participant_id)
            raise StudyRefusalError(
                "capacity",
                "The game server is full right now. Your place is kept: please try again "
                "in a moment.",
                float(exc.retry_after),
            ) from None
        # The reasons below name learners and settings: logged for the researcher, never
        # sent to the participant.
        except RuntimeError as exc:
            await run_in_threadpool(_drop_trial, make, trial_id, ref.participant_id)
            log.warning("study trial of participant %s refused: %s", ref.participant_id, exc)
            raise StudyRefusalError(
                "capacity",
                "The game server is busy right now. Please try again in a minute.",
                60.0,
            ) from None
        except ValueError as exc:  # a saved policy that no longer fits, a bad setting
            await run_in_threadpool(_drop_trial, make, trial_id, ref.participant_id)
            log.error("study trial of participant %s not built: %s", ref.participant_id, exc)
            raise HTTPException(
                status.HTTP_500_INTERNAL_SERVER_ERROR,
                "This study's game could not be started; the researcher has been told. "
                "Please try again later.",
            ) from None
        await run_in_threadpool(_attach_session, make, trial_id, live.db_id)
        live.on_time_up = functools.partial(
            _finish_at_time_up, make, registry, request, ref.participant_id, trial_id, clock
        )
        return await run_in_threadpool(_view_of, make, trial_id, registry, settings)


async def _finish_at_time_up(
    make: sessionmaker[Session],
    registry: SessionRegistry,
    request: Request,
    pid: int,
    trial_id: int,
    clock: Callable[[], datetime],
) -> None:
    """A trial's session stopped at its time up: end it and record the outcome now, not
    when the page asks (it may have been closed at the last second); idempotent with the
    page's own end request."""
    async with _participant_lock(request, pid):
        await finish_trial(make, registry, trial_id, clock())


def _view_of(
    make: sessionmaker[Session], trial_id: int, registry: SessionRegistry, settings: Settings
) -> TrialView:
    with make() as db:
        trial = db.get(ParticipantTrial, trial_id)
        assert trial is not None
        return trial_view(db, trial, registry, settings)


@router.post("/{slug}/practice", status_code=status.HTTP_201_CREATED)
async def start_practice(
    ref: ParticipantDep,
    request: Request,
    registry: RegistryDep,
    settings: SettingsDep,
    clock: ClockDep,
) -> TrialView:
    """Start the practice trial (never learned from); the unfinished one if it exists."""
    return await _start("practice", ref, request, registry, settings, clock)


@router.post("/{slug}/trials", status_code=status.HTTP_201_CREATED)
async def start_trial(
    ref: ParticipantDep,
    request: Request,
    registry: RegistryDep,
    settings: SettingsDep,
    clock: ClockDep,
) -> TrialView:
    """Start my next trial (the unfinished one if it is still live: one at a time)."""
    return await _start("trial", ref, request, registry, settings, clock)


def _my_trial(make: sessionmaker[Session], pid: int, index: int) -> int:
    with make() as db:
        p = db.get(Participant, pid)
        assert p is not None
        trial = next((t for t in p.trials if t.index == index), None)
        if trial is None:
            raise HTTPException(status.HTTP_404_NOT_FOUND, f"you have no trial {index}")
        return trial.id


@router.get("/{slug}/trials/{index}")
async def trial_state(
    index: int,
    ref: ParticipantDep,
    request: Request,
    registry: RegistryDep,
    settings: SettingsDep,
    clock: ClockDep,
) -> TrialView:
    """A trial's state: live (time left, a nudge when idle) or its outcome. A live trial
    whose time is up, or whose participant gave no input for
    ``study_idle_inactive_seconds``, is ended here (the latter marked inactive)."""
    make = _sessions(request)
    trial_id = await run_in_threadpool(_my_trial, make, ref.participant_id, index)
    view = await run_in_threadpool(_view_of, make, trial_id, registry, settings)
    if view.live and view.session_id is not None:
        live = registry.get(view.session_id)
        if live is not None:
            verdict = idle_verdict(
                idle_seconds(live),
                settings.study_idle_nudge_seconds,
                settings.study_idle_inactive_seconds,
            )
            if trial_time_up(live) or verdict is Idle.INACTIVE:
                async with _participant_lock(request, ref.participant_id):
                    await finish_trial(
                        make, registry, trial_id, clock(), inactive=verdict is Idle.INACTIVE
                    )
                view = await run_in_threadpool(_view_of, make, trial_id, registry, settings)
    return view


@router.post("/{slug}/trials/{index}/end")
async def end_trial(
    index: int,
    ref: ParticipantDep,
    request: Request,
    registry: RegistryDep,
    settings: SettingsDep,
    clock: ClockDep,
) -> TrialView:
    """End my trial (at its time up; earlier, the missing ticks count as idle) and get
    its outcome: the share of ticks I drove and whether it counted. Idempotent."""
    make = _sessions(request)
    trial_id = await run_in_threadpool(_my_trial, make, ref.participant_id, index)
    async with _participant_lock(request, ref.participant_id):
        await finish_trial(make, registry, trial_id, clock())
    return await run_in_threadpool(_view_of, make, trial_id, registry, settings)


@router.post("/{slug}/questionnaire")
def answer_questionnaire(
    body: QuestionnaireBody,
    ref: ParticipantDep,
    db: SessionDep,
    settings: SettingsDep,
    registry: RegistryDep,
    clock: ClockDep,
) -> AssignmentView:
    p, study = _load(db, ref.participant_id)
    try:
        journey.submit_questionnaire(db, p, study, body.likert, body.free_text, clock())
    except ValueError as exc:
        if isinstance(exc, StudyRefusalError):
            raise
        raise unprocessable(str(exc), "likert") from None
    return assignment_view(db, p, study, registry, settings, clock())


@router.post("/{slug}/complete")
def complete(
    ref: ParticipantDep, db: SessionDep, settings: SettingsDep, clock: ClockDep
) -> CompletionView:
    """The completion code and the redirect, once the completion rules hold (the answer
    says what is missing otherwise). Asking again gives the same code."""
    p, study = _load(db, ref.participant_id)
    return completion_view(p, study, journey.complete(db, p, study, clock()))
