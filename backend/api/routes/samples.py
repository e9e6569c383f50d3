"""Dataset export of a session's per-tick log: streamed CSV, Parquet, and a zipped
LeRobotDataset v3 (``backend/storage/dataset.py``). A live session is flushed first, so the
export holds every tick so far."""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

import pyarrow.parquet as pq
from fastapi import APIRouter, Request, Response
from fastapi.responses import StreamingResponse
from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool

from backend.api.deps import CurrentUser, RegistryDep, SessionDep, owned_session
from backend.sessions.factory import platform_spaces
from backend.storage.dataset import session_table, write_lerobot
from backend.storage.export import iter_csv
from backend.storage.models import PlaySession

router = APIRouter(prefix="/api/sessions", tags=["samples"])


async def _exportable(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> PlaySession:
    row = owned_session(db, user, session_id)
    if registry.get(session_id) is not None:
        await registry.flush()
    return row


def _attachment(name: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{name}"'}


@router.get("/{session_id}/samples.csv")
async def export_csv(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> StreamingResponse:
    """One row per tick, ordered by tick (columns in ``backend/storage/export.py``)."""
    row = await _exportable(session_id, user, db, registry)
    perception, actuation = platform_spaces(row.platform)
    body = iter_csv(request.app.state.engine, row.id, perception.names, actuation.names)
    return StreamingResponse(
        body, media_type="text/csv", headers=_attachment(f"session-{session_id}.csv")
    )


def _parquet_bytes(engine: Engine, row: PlaySession) -> bytes:
    perception, actuation = platform_spaces(row.platform)
    buf = io.BytesIO()
    pq.write_table(session_table(engine, row.id, perception.names, actuation.names), buf)
    return buf.getvalue()


@router.get("/{session_id}/samples.parquet")
async def export_parquet(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> Response:
    row = await _exportable(session_id, user, db, registry)
    data = await run_in_threadpool(_parquet_bytes, request.app.state.engine, row)
    return Response(
        data,
        media_type="application/vnd.apache.parquet",
        headers=_attachment(f"session-{session_id}.parquet"),
    )


def _lerobot_zip(engine: Engine, row: PlaySession, fps: int) -> bytes:
    perception, actuation = platform_spaces(row.platform)
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        write_lerobot(
            engine,
            row.id,
            root,
            perception=perception.names,
            actuation=actuation.names,
            fps=fps,
            task=row.task or row.platform,
            robot_type=f"rgame_{row.platform}",
        )
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for path in sorted(root.rglob("*")):
                if path.is_file():
                    z.write(path, path.relative_to(root).as_posix())
        return buf.getvalue()


@router.get("/{session_id}/lerobot.zip")
async def export_lerobot(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> Response:
    """The session as a LeRobotDataset v3 (zip of ``meta/`` and ``data/``)."""
    row = await _exportable(session_id, user, db, registry)
    fps = request.app.state.settings.tick_hz
    data = await run_in_threadpool(_lerobot_zip, request.app.state.engine, row, fps)
    return Response(
        data, media_type="application/zip", headers=_attachment(f"session-{session_id}.zip")
    )
