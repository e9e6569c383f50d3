"""Admin: watch a saved policy play — its perception next to the true-world render.

The policy row is read, and the simulation stepped and rendered, in the thread pool, not
on the event loop."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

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


class WatchView(BaseModel):
    """What the watched robot perceived and did at ``tick``, and the world as it is."""

    id: int
    policy_id: int
    task: str
    location: int
    tick: int
    perception: list[float]
    action: list[float]
    confidence: float
    events: list[str] = Field(description="the last tick's events (e.g. goal)")
    goals: int
    world_png: str = Field(description="data: URL of the true-world render (PNG)")


class WatchStep(BaseModel):
    model_config = ConfigDict(extra="forbid")

    ticks: int = Field(1, ge=1, le=30)


@router.post("", status_code=status.HTTP_201_CREATED)
def start_watch(body: WatchCreate, request: Request, _: AdminUser, db: SessionDep) -> WatchView:
    return WatchView(**_start(db, _runner(request), body))


def _start(db: Session, runner: WatchRunner, body: WatchCreate) -> dict[str, Any]:
    policy = db.get(Policy, body.policy_id)
    if policy is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such policy")
    task = body.task or ("goalie" if (policy.meta or {}).get("task") == "goalie" else "score")
    try:
        return runner.start(policy.id, policy.snapshot, task, body.location, body.seed)
    except ValueError as exc:
        raise unprocessable(str(exc)) from None


@router.post("/{watch_id}/step")
def step_watch(watch_id: int, body: WatchStep, request: Request, _: AdminUser) -> WatchView:
    view = _runner(request).step(watch_id, body.ticks)
    if view is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such watch (closed or evicted)")
    return WatchView(**view)
