"""All routers of the API, gathered for the app factory."""

from __future__ import annotations

from fastapi import APIRouter

from backend.api import ws
from backend.api.routes import (
    admin,
    auth,
    crowd,
    demonstrators,
    evaluations,
    leaderboard,
    participate,
    policies,
    samples,
    sessions,
    shootouts,
    studies,
    tasks,
    users,
    watch,
)

api_router = APIRouter()
for module in (
    auth,
    users,
    sessions,
    samples,
    policies,
    admin,
    demonstrators,
    evaluations,
    leaderboard,
    tasks,
    watch,
    studies,
    participate,
    crowd,
    shootouts,
    ws,
):
    api_router.include_router(module.router)
