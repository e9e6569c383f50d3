"""The shootout challenge (docs/crowd.md): a person against a scope's current crowd policy.

``GET /api/shootouts/opponents`` lists the crowd robots the user may challenge;
``POST /api/shootouts`` starts a shootout (``scope``, ``shots`` 1–13, ``shot_seconds``
5–60, defaults from the settings: 5 shots of 30 s; optional ``seed``) and answers with its
live session to join over the websocket (``/ws/sessions/{id}``, as any play session);
``GET /api/shootouts/{id}`` is its score, live while it is played; ``GET /api/shootouts``
lists mine. The leaderboard shows the finished ones, person against robot.

The crowd policy plays the role it learned: a goalie scope's (``aibo/goalie``, a goalie
study) keeps goal while the person shoots; a scorer scope's (``aibo/ugs``, ``aibo/mgs``, a
score study) shoots while the person keeps goal (``backend/sim/shootout.py``).

Who may challenge what: a task scope (``aibo/<task>``), any logged-in user except a
crowd study's participant, who challenges their own study's robot (``study/<id>``) once
they have finished it (the thanks page); the study's researcher and the admins may try
it too. Another study is 403, an unknown one 404; a scope without a current crowd policy
is 409. Another user's shootout is 404.
"""

from __future__ import annotations

import secrets
from typing import Literal

from fastapi import APIRouter, HTTPException, Query, Response, status
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from backend.api.deps import (
    CurrentUser,
    RegistryDep,
    SessionDep,
    SettingsDep,
    set_replica_cookie,
)
from backend.api.errors import ADMISSION_RESPONSES, unprocessable
from backend.api.ids import PathRowId
from backend.api.timestamps import UtcDateTime
from backend.crowd.scope import robot_name, study_scope_key
from backend.crowd.versions import current_version
from backend.sessions.registry import SessionRegistry, account_class
from backend.sessions.shootouts import start_shootout
from backend.sim.platform import TICK_HZ
from backend.sim.shootout import (
    SHOT_SECONDS_RANGE,
    SHOTS_RANGE,
    ShootoutPlan,
    ShootoutScore,
    crowd_role,
    role_of_game,
)
from backend.sim.task import TASKS, get_task
from backend.storage.models import (
    CrowdVersion,
    Participant,
    ParticipantStatus,
    PlaySession,
    Policy,
    Role,
    SessionState,
    Shootout,
    ShootoutState,
    Study,
    User,
)

router = APIRouter(prefix="/api/shootouts", tags=["shootouts"])

SCOPE_PATTERN = r"^(aibo/(ugs|mgs|goalie)|study/[0-9]{1,9})$"


class ShootoutCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    scope: str = Field(
        pattern=SCOPE_PATTERN,
        description="whose crowd policy: aibo/ugs, aibo/mgs, aibo/goalie or study/<id>",
    )
    shots: int | None = Field(
        None, ge=SHOTS_RANGE[0], le=SHOTS_RANGE[1], description="default: shootout_shots (5)"
    )
    shot_seconds: float | None = Field(
        None,
        ge=SHOT_SECONDS_RANGE[0],
        le=SHOT_SECONDS_RANGE[1],
        description="a shot's time limit; default: shootout_shot_seconds (30)",
    )
    seed: int | None = Field(None, ge=0, lt=2**62, description="the same seed, the same shots")


class Opponent(BaseModel):
    scope: str
    robot: str = Field(description="the crowd robot's name on the leaderboard")
    version_number: int
    task: str = Field(description="the task the crowd policy learned")
    robot_role: Literal["scorer", "goalie"]
    human_role: Literal["scorer", "goalie"] = Field(description="what the challenger plays")
    field_test_rate: float | None


class ShotOut(BaseModel):
    location: int = Field(description="1-based start location")
    goal: bool
    seconds: float


class ShootoutOut(BaseModel):
    id: int
    scope: str
    robot: str
    version_number: int
    human_role: Literal["scorer", "goalie"]
    robot_role: Literal["scorer", "goalie"]
    locations: list[int] = Field(description="each shot's start location, in order")
    shot_seconds: float
    state: Literal["playing", "finished", "abandoned"]
    played: int
    human_points: int = Field(description="goals when the person shoots, saves when they keep")
    robot_points: int
    winner: Literal["human", "robot", "draw"] | None = Field(description="once finished")
    shots: list[ShotOut]
    session_id: str | None = Field(description="the live session (join it to play)")
    websocket: str | None
    created_at: UtcDateTime | None
    finished_at: UtcDateTime | None


def _opponent(db: Session, scope: str, v: CrowdVersion) -> Opponent:
    task = _scope_task(db, scope)
    role = role_of_game(get_task(task).game)
    return Opponent(
        scope=scope,
        robot=robot_name(scope, v.number),
        version_number=v.number,
        task=task,
        robot_role=role,  # type: ignore[arg-type]
        human_role=crowd_role(role),  # type: ignore[arg-type]  (the other role)
        field_test_rate=v.success_rate,
    )


def _scope_task(db: Session, scope: str) -> str:
    kind, _, name = scope.partition("/")
    if kind == "aibo":
        return name
    study = db.get(Study, int(name))
    if study is None or study.platform != "aibo" or study.task not in TASKS:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such study")
    return study.task


def _participant(db: Session, user: User) -> Participant | None:
    return db.scalar(select(Participant).where(Participant.user_id == user.id))


def may_challenge(db: Session, user: User, scope: str) -> None:
    """Raise 403 / 404 unless ``user`` may challenge ``scope`` (module docstring)."""
    kind, _, name = scope.partition("/")
    part = _participant(db, user)
    if kind == "aibo":
        if part is not None and user.role is not Role.ADMIN:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, "a study's participant challenges their study's robot"
            )
        return
    study = db.get(Study, int(name))
    if study is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such study")
    if user.role is Role.ADMIN or study.owner_id == user.id:
        return
    if part is None or part.study_id != study.id:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "only the study's participants")
    if part.status is not ParticipantStatus.COMPLETED:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "finish the study first")


def _current(db: Session, scope: str) -> tuple[CrowdVersion, Policy]:
    v = current_version(db, scope)
    policy = None if v is None else db.get(Policy, v.policy_id)
    if v is None or policy is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT, f"there is no crowd policy for {scope} yet to challenge"
        )
    return v, policy


def opponents_for(db: Session, user: User, task_scopes: list[str]) -> list[Opponent]:
    """The crowd robots ``user`` may challenge now (current policies only)."""
    part = _participant(db, user)
    keys = list(task_scopes)
    if part is not None and user.role is not Role.ADMIN:
        keys = [study_scope_key(part.study_id)]
    out = []
    for key in keys:
        try:
            may_challenge(db, user, key)
            v = current_version(db, key)
            if v is not None:
                out.append(_opponent(db, key, v))
        except HTTPException:
            continue
    return out


def shootout_out(db: Session, row: Shootout, registry: SessionRegistry) -> ShootoutOut:
    """The response of one shootout: the live score while its session plays, else the
    stored one (a row left ``playing`` by a server that stopped is abandoned)."""
    sess = None if row.session_id is None else db.get(PlaySession, row.session_id)
    live = None if sess is None else registry.get(sess.public_id)
    plan = ShootoutPlan(row.human_role, tuple(row.locations), row.seed, row.shot_seconds)
    state = row.state.value
    if live is not None and live.match is not None and state == "playing":
        score = live.match.score
        if live.state is SessionState.ENDED:
            state = "finished" if score.over else "abandoned"
        shots = [(o.location, o.goal, o.ticks) for o in score.outcomes]
    else:
        score = ShootoutScore(plan)
        for s in row.shots:
            score.record(bool(s["goal"]), int(s["ticks"]))
        if state == "playing":
            state = "abandoned"
        shots = [(int(s["location"]), bool(s["goal"]), int(s["ticks"])) for s in row.shots]
    return ShootoutOut(
        id=row.id,
        scope=row.scope,
        robot=robot_name(row.scope, row.version_number),
        version_number=row.version_number,
        human_role=plan.human_role,  # type: ignore[arg-type]
        robot_role=plan.crowd_role,  # type: ignore[arg-type]
        locations=list(plan.locations),
        shot_seconds=plan.shot_seconds,
        state=state,  # type: ignore[arg-type]
        played=score.played,
        human_points=score.human_points,
        robot_points=score.robot_points,
        winner=score.winner,  # type: ignore[arg-type]
        shots=[ShotOut(location=loc, goal=g, seconds=round(t / TICK_HZ, 2)) for loc, g, t in shots],
        session_id=None if sess is None else sess.public_id,
        websocket=None if sess is None else f"/ws/sessions/{sess.public_id}",
        created_at=row.created_at,
        finished_at=row.finished_at,
    )


def _owned(db: Session, user: User, shootout_id: int) -> Shootout:
    row = db.get(Shootout, shootout_id)
    if row is None or (row.user_id != user.id and user.role is not Role.ADMIN):
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such shootout")
    return row


@router.get("/opponents")
def list_opponents(user: CurrentUser, db: SessionDep, settings: SettingsDep) -> list[Opponent]:
    """The crowd robots I may challenge now, each with the role I would play."""
    return opponents_for(db, user, list(settings.crowd_scopes))


@router.post("", status_code=status.HTTP_201_CREATED, responses=ADMISSION_RESPONSES)
async def create_shootout(
    body: ShootoutCreate,
    response: Response,
    user: CurrentUser,
    db: SessionDep,
    registry: RegistryDep,
    settings: SettingsDep,
) -> ShootoutOut:
    """Start a shootout against the scope's current crowd policy; join its session."""

    def prepare() -> tuple[CrowdVersion, Policy, str]:
        may_challenge(db, user, body.scope)
        v, policy = _current(db, body.scope)
        task = _scope_task(db, body.scope)
        return v, policy, role_of_game(get_task(task).game)

    version, policy, robot_role = await run_in_threadpool(prepare)
    seed = secrets.randbelow(2**31) if body.seed is None else body.seed
    try:
        plan = ShootoutPlan.draw(
            crowd_role(robot_role),
            settings.shootout_shots if body.shots is None else body.shots,
            seed,
            settings.shootout_shot_seconds if body.shot_seconds is None else body.shot_seconds,
        )
    except ValueError as exc:
        raise unprocessable(str(exc)) from None
    version_number, policy_id, snapshot = version.number, policy.id, policy.snapshot

    def row(session_db_id: int) -> Shootout:
        return Shootout(
            user_id=user.id,
            session_id=session_db_id,
            scope=body.scope,
            version_number=version_number,
            policy_id=policy_id,
            human_role=plan.human_role,
            locations=list(plan.locations),
            seed=plan.seed,
            shot_seconds=plan.shot_seconds,
            state=ShootoutState.PLAYING,
            shots=[],
            human_points=0,
            robot_points=0,
        )

    try:
        _, shootout_id = await start_shootout(
            registry,
            plan,
            snapshot,
            user_id=user.id,
            account=account_class(user),
            row=row,
            run_db=registry.run_db,
            make=registry.db,
            hold_max_age=settings.hold_max_age_ticks,
            policy_id=policy_id,
        )
    except ValueError as exc:
        raise unprocessable(str(exc)) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None

    def view() -> ShootoutOut:
        stored = db.get(Shootout, shootout_id)
        assert stored is not None
        return shootout_out(db, stored, registry)

    # behind the proxy the shootout's later requests follow this process (its live match)
    set_replica_cookie(response, settings)
    return await run_in_threadpool(view)


@router.get("")
def list_shootouts(
    user: CurrentUser,
    db: SessionDep,
    registry: RegistryDep,
    limit: int = Query(20, ge=1, le=100),
) -> list[ShootoutOut]:
    """My shootouts, newest first."""
    rows = db.scalars(
        select(Shootout)
        .where(Shootout.user_id == user.id)
        .order_by(Shootout.id.desc())
        .limit(limit)
    )
    return [shootout_out(db, r, registry) for r in rows]


@router.get("/{shootout_id}")
def get_shootout(
    shootout_id: PathRowId, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> ShootoutOut:
    """One of my shootouts: its score (live while it is played)."""
    return shootout_out(db, _owned(db, user, shootout_id), registry)
