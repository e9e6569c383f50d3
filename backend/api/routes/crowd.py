"""The crowd policies (backend/crowd/, docs/crowd.md) — per scope the current crowd policy,
every version with its lineage, data window, participants and weights, and the learning
curve (each version's field-test rate, learned / HCC, participants, pairs).

A scope is named by two path segments: ``aibo/<task>`` (the sessions of a task outside
studies) or ``study/<id>`` (a study's participants). Versions list the demonstrators by
user id with their weights: a task scope is the admins' (as the demonstrators view), a
study's scope also its researcher's (another's study is 404, as a missing one); everyone
else gets 403.
"""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.api.deps import AdminUser, CurrentUser, SessionDep
from backend.api.study_deps import get_study_manager, managed_study
from backend.api.timestamps import UtcDateTime
from backend.crowd import versions
from backend.crowd.scope import parse_task_scope, study_scope_key
from backend.storage.models import CrowdVersion, Role, Study, StudyState, User

router = APIRouter(prefix="/api/crowd", tags=["crowd"])


class DemonstratorWeight(BaseModel):
    user_id: int
    pairs: int = Field(description="demonstrated pairs in the scope up to the window's end")
    held: int = Field(description="of them held in the trainer's bounded memory")
    used: int = Field(description="of them in the training set")
    weight: float = Field(description="pooled 1; weighted: reliability; filtered: 0 or 1")
    reliability: float | None = Field(description="data-based, in (0, 1]; null: not judged")
    noise_var: float | None


class DataWindow(BaseModel):
    after_sample_id: int = Field(description="rows after this samples.id are new here")
    through_sample_id: int = Field(description="the version learned from rows up to this id")
    first_wall_time: float | None = Field(description="Unix seconds of the oldest pair held")
    last_wall_time: float | None


class FieldTest(BaseModel):
    successes: int | None
    trials: int | None
    success_rate: float | None
    hcc_rate: float | None = Field(description="the task's HCC on the same trials")
    learned_over_hcc: float | None
    evaluation_id: int | None


class GateDecision(BaseModel):
    promote: bool
    reason: str
    candidate_rate: float | None = None
    candidate_upper: float | None = None
    current_rate: float | None = None


class CrowdVersionOut(BaseModel):
    scope: str
    number: int
    status: Literal["trained", "evaluating", "promoted", "rejected", "failed"]
    current: bool = Field(description="the scope's current crowd policy")
    policy_id: int
    parent_number: int | None = Field(description="the current version when it was built")
    created_at: UtcDateTime | None
    decided_at: UtcDateTime | None
    mode: str
    applied_mode: str = Field(description="pooled when fewer than two could be judged")
    threshold: float
    learner_kind: str
    window: DataWindow
    pairs_total: int
    pairs_new: int
    pairs_held: int
    training_points: int
    participants: int
    train_seconds: float | None
    demonstrators: list[DemonstratorWeight]
    field_test: FieldTest
    decision: GateDecision | None


class CurvePoint(BaseModel):
    number: int
    status: str
    current: bool
    created_at: UtcDateTime | None
    success_rate: float | None
    hcc_rate: float | None
    learned_over_hcc: float | None
    participants: int
    pairs_total: int
    training_points: int


class LearningCurve(BaseModel):
    scope: str
    current_number: int | None
    points: list[CurvePoint] = Field(description="every version, oldest first")


class ScopeSummary(BaseModel):
    scope: str
    versions: int
    current: CrowdVersionOut | None


class TrainerStatus(BaseModel):
    enabled: bool = Field(description="this server starts the trainer (crowd_trainer)")
    worker: dict[str, Any] | None = Field(description="its process: running, pid, restarts")
    scopes: list[str]


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or not b else round(a / b, 4)


def version_out(
    v: CrowdVersion, current_id: int | None, numbers: dict[int, int]
) -> CrowdVersionOut:
    """The response of one version (``numbers``: version id -> number, for the parent)."""
    return CrowdVersionOut(
        scope=v.scope,
        number=v.number,
        status=v.status.value,
        current=v.id == current_id,
        policy_id=v.policy_id,
        parent_number=None if v.parent_id is None else numbers.get(v.parent_id),
        created_at=v.created_at,
        decided_at=v.decided_at,
        mode=v.mode,
        applied_mode=v.applied_mode,
        threshold=v.threshold,
        learner_kind=v.learner_kind,
        window=DataWindow(
            after_sample_id=v.after_sample_id,
            through_sample_id=v.through_sample_id,
            first_wall_time=v.first_wall_time,
            last_wall_time=v.last_wall_time,
        ),
        pairs_total=v.pairs_total,
        pairs_new=v.pairs_new,
        pairs_held=v.pairs_held,
        training_points=v.training_points,
        participants=v.participants,
        train_seconds=v.train_seconds,
        demonstrators=[DemonstratorWeight(**d) for d in v.demonstrators],
        field_test=FieldTest(
            successes=v.successes,
            trials=v.trials,
            success_rate=v.success_rate,
            hcc_rate=v.hcc_rate,
            learned_over_hcc=_ratio(v.success_rate, v.hcc_rate),
            evaluation_id=v.evaluation_id,
        ),
        decision=None if v.decision is None else GateDecision(**v.decision),
    )


def scope_key(db: Session, user: User, platform: str, name: str) -> str:
    """The scope of a path that ``user`` may see (module docstring): ``aibo/<task>`` for
    admins, ``study/<id>`` for its researcher too; 403 / 404 otherwise."""
    if platform == "study":
        get_study_manager(user)  # 403 for anyone who manages no studies
        if not name.isdigit():
            raise HTTPException(status.HTTP_404_NOT_FOUND, "no such study")
        return study_scope_key(managed_study(db, user, int(name)).id)
    if user.role is not Role.ADMIN:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "admin role required")
    key = f"{platform}/{name}"
    try:
        parse_task_scope(key)
    except ValueError:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such crowd scope") from None
    return key


def _all(db: Session, key: str) -> tuple[list[CrowdVersion], int | None, dict[int, int]]:
    rows = versions.list_versions(db, key)
    current = versions.current_version(db, key)
    return rows, None if current is None else current.id, {v.id: v.number for v in rows}


@router.get("/trainer")
def trainer_status(request: Request, _: AdminUser) -> TrainerStatus:
    """Whether this server runs the trainer, and its worker process."""
    cfg = request.app.state.settings
    worker = getattr(request.app.state, "crowd_worker", None)
    return TrainerStatus(
        enabled=cfg.crowd_trainer,
        worker=None if worker is None else worker.status(),
        scopes=list(cfg.crowd_scopes),
    )


@router.get("/scopes")
def list_scopes(request: Request, _: AdminUser, db: SessionDep) -> list[ScopeSummary]:
    """The configured task scopes and every study's (not a draft), each with its current
    crowd policy."""
    keys = list(request.app.state.settings.crowd_scopes)
    keys += [
        study_scope_key(i)
        for i in db.scalars(
            select(Study.id).where(Study.state != StudyState.DRAFT).order_by(Study.id)
        )
    ]
    out = []
    for key in keys:
        rows, current_id, numbers = _all(db, key)
        current = next((v for v in rows if v.id == current_id), None)
        out.append(
            ScopeSummary(
                scope=key,
                versions=len(rows),
                current=None if current is None else version_out(current, current_id, numbers),
            )
        )
    return out


@router.get("/{platform}/{name}/current")
def current_policy(platform: str, name: str, user: CurrentUser, db: SessionDep) -> CrowdVersionOut:
    """The scope's current crowd policy (404 while there is none)."""
    rows, current_id, numbers = _all(db, scope_key(db, user, platform, name))
    current = next((v for v in rows if v.id == current_id), None)
    if current is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no crowd policy yet for this scope")
    return version_out(current, current_id, numbers)


@router.get("/{platform}/{name}/versions")
def list_crowd_versions(
    platform: str, name: str, user: CurrentUser, db: SessionDep
) -> list[CrowdVersionOut]:
    """Every version of the scope, newest first."""
    rows, current_id, numbers = _all(db, scope_key(db, user, platform, name))
    return [version_out(v, current_id, numbers) for v in reversed(rows)]


@router.get("/{platform}/{name}/curve")
def learning_curve(platform: str, name: str, user: CurrentUser, db: SessionDep) -> LearningCurve:
    """Each version's field-test rate, learned / HCC, participants and pairs."""
    key = scope_key(db, user, platform, name)
    rows, current_id, _numbers = _all(db, key)
    return LearningCurve(
        scope=key,
        current_number=next((v.number for v in rows if v.id == current_id), None),
        points=[
            CurvePoint(
                number=v.number,
                status=v.status.value,
                current=v.id == current_id,
                created_at=v.created_at,
                success_rate=v.success_rate,
                hcc_rate=v.hcc_rate,
                learned_over_hcc=_ratio(v.success_rate, v.hcc_rate),
                participants=v.participants,
                pairs_total=v.pairs_total,
                training_points=v.training_points,
            )
            for v in rows
        ],
    )
