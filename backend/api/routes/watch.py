"""Admin: watch a saved policy play — its perception next to the true-world render."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from backend.api.deps import AdminUser, SessionDep
from backend.api.errors import unprocessable
from backend.api.ids import RowId
from backend.api.watch import WatchRunner
from backend.storage.models import Policy

router = APIRouter(prefix="/api/admin/watch", tags=["admin"])


def _runner(request: Request) -> WatchRunner:
    return request.app.state.watches  # made by the app's lifespan


class WatchCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    policy_id: RowId
    task: str | None = Field(None, pattern="^(score|goalie)$")
    location: int = Field(1, ge=1, le=13)
    seed: int = Field(0, ge=0, lt=2**31)


class WatchStep(BaseModel):
    model_config = ConfigDict(extra="forbid")

    ticks: int = Field(1, ge=1, le=30)


@router.post("", status_code=status.HTTP_201_CREATED)
async def start_watch(
    body: WatchCreate, request: Request, _: AdminUser, db: SessionDep
) -> dict[str, Any]:
    policy = db.get(Policy, body.policy_id)
    if policy is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such policy")
    task = body.task or ("goalie" if (policy.meta or {}).get("task") == "goalie" else "score")
    runner = _runner(request)
    try:
        return await run_in_threadpool(
            runner.start, policy.id, policy.snapshot, task, body.location, body.seed
        )
    except ValueError as exc:
        raise unprocessable(str(exc)) from None


@router.post("/{watch_id}/step")
async def step_watch(
    watch_id: int, body: WatchStep, request: Request, _: AdminUser
) -> dict[str, Any]:
    view = await run_in_threadpool(_runner(request).step, watch_id, body.ticks)
    if view is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such watch (closed or evicted)")
    return view
