"""Dataset export of a session's per-tick log (streamed CSV)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from backend.api.deps import CurrentUser, RegistryDep, SessionDep, owned_session
from backend.sessions.factory import platform_spaces
from backend.storage.export import iter_csv

router = APIRouter(prefix="/api/sessions", tags=["samples"])


@router.get("/{session_id}/samples.csv")
async def export_csv(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> StreamingResponse:
    """One row per tick, ordered by tick; a live session is flushed first."""
    row = owned_session(db, user, session_id)
    if registry.get(session_id) is not None:
        await registry.flush()
    perception, actuation = platform_spaces(row.platform)
    body = iter_csv(request.app.state.engine, row.id, perception.names, actuation.names)
    return StreamingResponse(
        body,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="session-{session_id}.csv"'},
    )
