"""Dependencies and error answers shared by the study routes: the clock (overridable, so
tests move time instead of sleeping), the researcher gate, the study a researcher may
manage, the participant a token is, and the friendly refusal body.

Authorisation: managing studies needs the ``admin`` or ``researcher`` role (403 otherwise);
a researcher sees only the studies they own — another's is 404, as a missing one — and an
admin sees all. A participant's token reaches only its own assignment: any other study's
participant routes answer 404.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.responses import Response

from backend.api.deps import CurrentUser, SessionDep
from backend.api.study_schemas import Refusal
from backend.storage.models import Role, Study, User
from backend.studies.journey import participant_of
from backend.studies.lifecycle import StudyRefusalError

Clock = Callable[[], datetime]

REFUSAL_STATUS = {
    "not_open": status.HTTP_403_FORBIDDEN,
    "closed": status.HTTP_403_FORBIDDEN,
    "finished": status.HTTP_403_FORBIDDEN,
    "paused": status.HTTP_423_LOCKED,
    "full": status.HTTP_503_SERVICE_UNAVAILABLE,
    "capacity": status.HTTP_503_SERVICE_UNAVAILABLE,
    "conflict": status.HTTP_409_CONFLICT,
}
# In the OpenAPI schema of the participant's routes.
REFUSALS: dict[int | str, dict[str, Any]] = {
    code: {"model": Refusal, "description": "the study cannot take this step now"}
    for code in sorted(set(REFUSAL_STATUS.values()))
}
NO_STUDY = "There is no study at this address. Please check the link you were given."


def refusal_response(exc: StudyRefusalError) -> JSONResponse:
    body = Refusal(detail=exc.detail, reason=exc.reason, retry_after=exc.retry_after)  # type: ignore[arg-type]
    headers = {}
    if exc.retry_after is not None:
        headers["Retry-After"] = str(max(1, math.ceil(exc.retry_after)))
    return JSONResponse(body.model_dump(), REFUSAL_STATUS[exc.reason], headers)


class RefusalRoute(APIRoute):
    """A route whose :class:`StudyRefusalError` becomes the :class:`Refusal` body."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            try:
                return await handler(request)
            except StudyRefusalError as exc:
                return refusal_response(exc)

        return route


def study_clock() -> Clock:
    """Now, in UTC (tests override this dependency)."""
    return lambda: datetime.now(UTC)


ClockDep = Annotated[Clock, Depends(study_clock)]


def get_study_manager(user: CurrentUser) -> User:
    if user.role not in (Role.ADMIN, Role.RESEARCHER):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "researcher or admin role required")
    return user


StudyManager = Annotated[User, Depends(get_study_manager)]


def managed_study(db: Session, user: User, study_id: int) -> Study:
    """The study if ``user`` owns it or is an admin; 404 otherwise."""
    study = db.get(Study, study_id)
    if study is None or (user.role is not Role.ADMIN and study.owner_id != user.id):
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no such study")
    return study


def study_by_slug(db: Session, slug: str) -> Study:
    """A study participants may see (not a draft); 404 with a sentence otherwise."""
    study = db.scalar(select(Study).where(Study.slug == slug))
    if study is None or study.state.value == "draft":
        raise HTTPException(status.HTTP_404_NOT_FOUND, NO_STUDY)
    return study


@dataclass(frozen=True)
class ParticipantRef:
    participant_id: int
    study_id: int
    user_id: int


def get_participant(slug: str, user: CurrentUser, db: SessionDep) -> ParticipantRef:
    found = participant_of(db, slug, user.id)
    if found is None:
        study_by_slug(db, slug)  # an unknown study says so
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            "You have no place in this study yet: open the study link to start.",
        )
    p, study = found
    return ParticipantRef(p.id, study.id, user.id)


ParticipantDep = Annotated[ParticipantRef, Depends(get_participant)]
