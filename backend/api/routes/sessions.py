"""Play sessions: create (platform, task, learner, start, optional policy to start from: a
saved one of mine, or the task's current crowd policy), list my own, inspect, pause /
resume / end, reaction lag, live learner internals.

Database work never runs on the event loop, where every live session ticks: the plain
``def`` routes run in the thread pool, and the ``async`` ones (they await the registry or a
session) hand each database call to it with ``run_in_threadpool``."""

from __future__ import annotations

import secrets
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Response, status
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from backend.api.deps import (
    CurrentUser,
    RegistryDep,
    SessionDep,
    SettingsDep,
    is_study_participant,
    owned_session,
    set_replica_cookie,
    visible_policy,
)
from backend.api.errors import (
    ADMISSION_RESPONSES,
    learner_params_unprocessable,
    unprocessable,
)
from backend.api.ids import RowId
from backend.api.timestamps import UtcDateTime
from backend.crowd.scope import task_scope_key
from backend.crowd.versions import current_version
from backend.learners.base import LearnerFormatError
from backend.learners.registry import LiveLimitError
from backend.sessions.factory import DEFAULT_TRIAL_SECONDS, TRIAL_SECONDS_RANGE, SessionSpec
from backend.sessions.live import LiveSession
from backend.sessions.registry import SessionRegistry, account_class
from backend.storage.lag import LagSummary, session_lag
from backend.storage.models import PlaySession, Policy, SessionState, User

router = APIRouter(prefix="/api/sessions", tags=["sessions"])

# Set at creation when the app runs as one of several replicas: a proxy sends the requests
# that name no session (e.g. POST /api/policies, whose session is in the body) to the
# replica of the client's newest session (deploy/nginx.conf).


class SessionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    platform: str = Field("aibo", pattern="^(aibo|virtual)$")
    task: str | None = Field("ugs", pattern="^(ugs|mgs|goalie)$")
    demonstrator: str = Field("human", pattern="^(human|hgc|hcc|none)$")
    learner_kind: str | None = Field(None, description="see GET /api/learners; default: settings")
    learner_params: dict[str, Any] | None = None
    tau: float | None = Field(None, ge=0, le=1)
    learn_from_default: bool | None = None
    learning: bool = Field(
        True, description="false: the learner only predicts, never updates (nothing is learned)"
    )
    seed: int | None = Field(None, ge=0, lt=2**62)
    start: int | None = Field(None, ge=1, description="start location, 1-based (aibo: 1..13)")
    policy_id: RowId | None = Field(None, description="start from this saved policy")
    start_policy: Literal["crowd"] | None = Field(
        None,
        description=(
            "'crowd': start from the current crowd policy of the session's platform and task "
            "(docs/crowd.md); 409 while there is none"
        ),
    )
    trial_seconds: float = Field(
        DEFAULT_TRIAL_SECONDS,
        ge=TRIAL_SECONDS_RANGE[0],
        le=TRIAL_SECONDS_RANGE[1],
        description="length of a trial on the server's clock; at its end the episode ends",
    )


class SessionOut(BaseModel):
    id: str
    platform: str
    task: str | None
    demonstrator: str
    learner_kind: str
    learner_params: dict[str, Any]
    tau: float
    learn_from_default: bool
    seed: int | None
    state: str
    created_at: UtcDateTime | None
    ended_at: UtcDateTime | None
    user_id: int | None
    start_policy_id: int | None = Field(
        None, description="the saved policy (e.g. a crowd version's) its learner started from"
    )
    live: dict[str, Any] | None = None
    websocket: str


class SessionLag(BaseModel):
    session: str
    stored: LagSummary = Field(description="from the logged ticks (flushed first)")
    live: LagSummary | None = Field(
        None, description="the running session's own count (includes unflushed ticks)"
    )


class LearnerInternals(BaseModel):
    """``kind`` and the learner's ``introspect()`` figures (they differ per kind)."""

    model_config = ConfigDict(extra="allow")

    kind: str


async def learner_internals_of(live: LiveSession) -> LearnerInternals:
    """A live session's learner as the API shows it: ``kind`` and its ``introspect()``."""
    return LearnerInternals(**{"kind": live.spec.learner_kind, **(await live.learner_introspect())})


class LearnerHistory(BaseModel):
    kind: str
    every_seconds: float
    entries: list[dict[str, Any]] = Field(
        description="oldest first: tick, t, episode, points_seen, experts, memory_bytes"
    )


def session_out(
    row: PlaySession, registry: SessionRegistry, snapshot: dict[str, Any] | None = None
) -> SessionOut:
    """The row as the API shows it; ``live`` from this process's session, else from
    ``snapshot`` (the ``status`` its own process published, for a dashboard served
    elsewhere), else None."""
    live = registry.get(row.public_id)
    return SessionOut(
        id=row.public_id,
        platform=row.platform,
        task=row.task,
        demonstrator=row.demonstrator,
        learner_kind=row.learner_kind,
        learner_params=row.learner_params or {},
        tau=row.tau,
        learn_from_default=row.learn_from_default,
        seed=row.seed,
        state=(live.state if live is not None else row.state).value,
        created_at=row.created_at,
        ended_at=row.ended_at,
        user_id=row.user_id,
        start_policy_id=row.start_policy_id,
        live=live.status() if live is not None else snapshot,
        websocket=f"/ws/sessions/{row.public_id}",
    )


def crowd_start_policy(db: Session, platform: str, task: str | None) -> Policy:
    """The current crowd policy of ``platform`` / ``task`` (422 where there is no crowd
    scope, 409 while it has no current version)."""
    if platform != "aibo" or task is None:
        raise unprocessable("only aibo tasks have a crowd policy", "start_policy")
    current = current_version(db, task_scope_key(platform, task))
    policy = None if current is None else db.get(Policy, current.policy_id)
    if policy is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"there is no crowd policy for {platform}/{task} yet; start without one",
        )
    return policy


@router.post("", status_code=status.HTTP_201_CREATED, responses=ADMISSION_RESPONSES)
async def create_session(
    body: SessionCreate,
    response: Response,
    user: CurrentUser,
    db: SessionDep,
    registry: RegistryDep,
    settings: SettingsDep,
) -> SessionOut:
    snapshot = None
    kind = body.learner_kind or settings.learner_kind
    params = body.learner_params if body.learner_params is not None else settings.learner_params
    policy_id = body.policy_id
    if body.start_policy == "crowd":
        if body.policy_id is not None:
            raise unprocessable("give policy_id or start_policy, not both", "start_policy")
        policy = await run_in_threadpool(crowd_start_policy, db, body.platform, body.task)
        policy_id = policy.id
        snapshot, kind, params = policy.snapshot, policy.kind, dict(policy.params)
    elif body.policy_id is not None:
        policy = await run_in_threadpool(visible_policy, db, user, body.policy_id)
        snapshot, kind, params = policy.snapshot, policy.kind, dict(policy.params)
    spec = SessionSpec(
        platform=body.platform,
        task=body.task if body.platform == "aibo" else None,
        demonstrator=body.demonstrator,
        learner_kind=kind,
        learner_params=params,
        tau=settings.tau if body.tau is None else body.tau,
        learn_from_default=(
            settings.learn_from_default
            if body.learn_from_default is None
            else body.learn_from_default
        ),
        seed=secrets.randbelow(2**31) if body.seed is None else body.seed,
        start=body.start,
        hold_max_age=settings.hold_max_age_ticks,
        trial_seconds=body.trial_seconds,
        learning=body.learning,
    )
    try:
        spec.check()
    except (LiveLimitError, ValidationError) as exc:  # only the learner Config validates
        raise learner_params_unprocessable(exc) from None
    except ValueError as exc:
        raise unprocessable(str(exc)) from None
    try:
        live = await registry.create(
            spec, user.id, snapshot, policy_id, account=account_class(user)
        )
    except (ValueError, ValidationError, LearnerFormatError) as exc:
        raise unprocessable(str(exc)) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    row = await run_in_threadpool(db.get, PlaySession, live.db_id)
    assert row is not None
    set_replica_cookie(response, settings)
    return session_out(row, registry)


@router.get("")
def list_sessions(user: CurrentUser, db: SessionDep, registry: RegistryDep) -> list[SessionOut]:
    """My sessions, newest first (none for a study participant: its trials are the
    study's, see ``/api/participate``)."""
    if is_study_participant(db, user):
        return []
    rows = db.scalars(
        select(PlaySession).where(PlaySession.user_id == user.id).order_by(PlaySession.id.desc())
    )
    return [session_out(r, registry) for r in rows]


@router.get("/{session_id}")
def get_session(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> SessionOut:
    return session_out(owned_session(db, user, session_id), registry)


async def _live(
    session_id: str, user: User, db: Session, registry: SessionRegistry
) -> tuple[PlaySession, LiveSession]:
    row = await run_in_threadpool(owned_session, db, user, session_id)
    live = registry.get(session_id)
    if live is None or live.state is SessionState.ENDED:
        raise HTTPException(status.HTTP_409_CONFLICT, "the session has ended")
    return row, live


@router.post("/{session_id}/pause")
async def pause(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> SessionOut:
    row, live = await _live(session_id, user, db, registry)
    await live.pause()
    return session_out(row, registry)


@router.post("/{session_id}/resume")
async def resume(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> SessionOut:
    row, live = await _live(session_id, user, db, registry)
    await live.resume()
    return session_out(row, registry)


@router.post("/{session_id}/end")
async def end(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> SessionOut:
    row = await run_in_threadpool(owned_session, db, user, session_id)
    await registry.end(session_id)
    await run_in_threadpool(db.refresh, row)
    return session_out(row, registry)


@router.get("/{session_id}/lag")
async def lag(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> SessionLag:
    """Reaction lag in frames: ``stored`` from the logged ticks (flushed first), ``live``
    from the running session's own count (includes ticks not yet flushed)."""
    row = await run_in_threadpool(owned_session, db, user, session_id)
    live = registry.get(session_id)
    if live is not None:
        await registry.flush()
    stored = await run_in_threadpool(session_lag, db, row.id)
    return SessionLag(
        session=session_id,
        stored=LagSummary(**stored),
        live=None if live is None else LagSummary(**live.lag_stats()),
    )


@router.get("/{session_id}/learner")
async def learner_internals(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> LearnerInternals:
    """The live learner's ``introspect()`` figures."""
    _, live = await _live(session_id, user, db, registry)
    return await learner_internals_of(live)


@router.get("/{session_id}/learner/history")
def learner_history(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> LearnerHistory:
    """The live session's learner figures, one entry a second (oldest first, bounded):
    ``tick``, ``t`` (seconds), ``points_seen``, ``experts`` (ROGER: experts in the best
    particle; SOGP: basis vectors; LWPR: receptive fields), ``memory_bytes``."""
    owned_session(db, user, session_id)
    live = registry.get(session_id)
    if live is None:
        raise HTTPException(status.HTTP_409_CONFLICT, "the session is not live")
    return LearnerHistory(
        kind=live.spec.learner_kind,
        every_seconds=live.history_every_seconds,
        entries=live.learner_history(),
    )
