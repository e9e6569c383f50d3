"""Admin: field evaluations of saved policies (start, poll progress, read the table).

Plain ``def`` routes (FastAPI runs them in its thread pool); the field test itself runs in
the runner's own thread (``backend/api/evaluations.py``)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field

from backend.api.deps import AdminUser, SessionDep
from backend.api.errors import unprocessable
from backend.api.evaluations import EvaluationRunner
from backend.api.ids import RowId
from backend.storage.models import Policy

router = APIRouter(prefix="/api/admin/evaluations", tags=["admin"])


def _runner(request: Request) -> EvaluationRunner:
    return request.app.state.evaluations  # made by the app's lifespan


class EvaluationCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    policy_id: RowId
    task: str | None = Field(
        None, pattern="^(score|goalie)$", description="default: from the policy's session task"
    )
    trials_per_location: int = Field(1, ge=1, le=5)
    locations: list[int] | None = Field(None, min_length=1, max_length=13)
    max_ticks: int = Field(900, ge=1, le=4500, description="per trial (30 Hz)")
    seed: int = Field(0, ge=0, lt=2**31)


class EvaluationOut(BaseModel):
    """An evaluation job (``EvaluationJob.to_dict``)."""

    id: int
    policy_id: int
    task: str
    trials_per_location: int
    locations: list[int] | None
    max_ticks: int
    seed: int
    state: Literal["running", "done", "error"]
    done: int = Field(description="trials finished")
    total: int = Field(description="trials in all")
    progress: float = Field(description="done / total")
    result: dict[str, Any] | None = Field(
        description="the field test's table (``FieldTestResult.to_dict``) once done"
    )
    error: str | None
    started_at: float = Field(description="Unix seconds")
    finished_at: float | None


@router.post("", status_code=status.HTTP_202_ACCEPTED)
def start_evaluation(
    body: EvaluationCreate, request: Request, _: AdminUser, db: SessionDep
) -> EvaluationOut:
    policy = db.get(Policy, body.policy_id)
    if policy is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such policy")
    task = body.task
    if task is None:
        task = "goalie" if (policy.meta or {}).get("task") == "goalie" else "score"
    if body.locations is not None and not all(1 <= i <= 13 for i in body.locations):
        raise unprocessable("locations are 1..13", "locations")
    try:
        job = _runner(request).start(
            policy.id,
            policy.snapshot,
            task,
            trials_per_location=body.trials_per_location,
            locations=body.locations,
            max_ticks=body.max_ticks,
            seed=body.seed,
        )
    except ValueError as exc:
        raise unprocessable(str(exc)) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    return EvaluationOut(**job.to_dict())


@router.get("")
def list_evaluations(request: Request, _: AdminUser) -> list[EvaluationOut]:
    return [EvaluationOut(**j) for j in _runner(request).list()]


@router.get("/{job_id}")
def get_evaluation(job_id: int, request: Request, _: AdminUser) -> EvaluationOut:
    job = _runner(request).get(job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such evaluation")
    return EvaluationOut(**job)
