"""The soccer tasks as the page and clients see them (:mod:`backend.sim.task`).

``GET /api/tasks`` lists every task with its title, one-sentence goal, game, trial length
and the 1-based start locations with their names, so the page labels tasks and locations
from the one definition the simulator, the field test and the bots use. Public: nothing in
it is private, and the home page shows it before anyone logs in.
"""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from backend.sim.task import TASKS, Task, locations

router = APIRouter(prefix="/api/tasks", tags=["tasks"])


class StartLocationOut(BaseModel):
    index: int = Field(description="1-based, as in every API field named start or location")
    name: str


class TaskOut(BaseModel):
    name: str = Field(description="the id a session's task field takes")
    title: str
    description: str = Field(description="what to do, in one sentence")
    game: str = Field(description='"score" (put the ball in the goal) or "goalie"')
    trial_seconds: float
    trials_per_location: int = Field(description="trials per location in the field test")
    start_locations: list[StartLocationOut]


def task_out(task: Task) -> TaskOut:
    """The public description of ``task``."""
    return TaskOut(
        name=task.name,
        title=task.title,
        description=task.description,
        game=task.game,
        trial_seconds=task.trial_seconds,
        trials_per_location=task.trials_per_location,
        start_locations=[StartLocationOut(index=loc.index, name=loc.name) for loc in locations()],
    )


@router.get("", response_model=list[TaskOut])
def list_tasks() -> list[TaskOut]:
    """Every task, in the order of the thesis' Table 5.1 (ugs, mgs, goalie)."""
    return [task_out(t) for t in TASKS.values()]
