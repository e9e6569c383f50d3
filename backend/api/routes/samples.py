"""Dataset export of a session's per-tick log: streamed CSV, Parquet, and a zipped
LeRobotDataset v3 (``backend/storage/dataset.py``). A live session is flushed first, so the
export holds every tick so far.

Every export streams in bounded memory and off the event loop: the rows are read from the
database in batches (``yield_per``), and the body is a synchronous iterator advanced a
piece at a time on the app's one export thread (``app.state.exports``), never on the
loop. One thread for all exports bounds what they take from the loop (the GIL) however
many run at once (they take turns, a piece each), and keeps each export's allocations in
one thread's heap (Arrow's allocator caches freed memory per thread). A Parquet export of
200 k ticks grew the server by 514 MB when built whole, by 63 MB in row groups of 10 000
ticks made on the request pool's threads, and by 47 MB in row groups of 5 000 on this one
thread (``tests/test_export_memory.py`` holds it to 100 MB). CSV goes out a batch of rows
at a time, Parquet a row group at a time;
the LeRobot zip is built in a temporary directory (a row group at a time) and then sent
from disk in :data:`FILE_CHUNK` pieces.
"""

from __future__ import annotations

import asyncio
import shutil
import tempfile
import zipfile
from collections.abc import AsyncIterator, Iterator
from concurrent.futures import Executor
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool

from backend.api.deps import CurrentUser, RegistryDep, SessionDep, owned_session
from backend.sessions.factory import platform_spaces
from backend.storage.dataset import iter_parquet, write_lerobot
from backend.storage.export import iter_csv
from backend.storage.models import PlaySession

router = APIRouter(prefix="/api/sessions", tags=["samples"])

FILE_CHUNK = 1 << 20
"""Bytes per piece of a file sent from disk."""


async def _exportable(
    session_id: str, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> PlaySession:
    row = await run_in_threadpool(owned_session, db, user, session_id)
    if registry.get(session_id) is not None:
        await registry.flush()
    return row


async def in_export_thread(body: Iterator[bytes], exports: Executor) -> AsyncIterator[bytes]:
    """The pieces of ``body``, each made on the ``exports`` thread; ``body`` is closed
    there too, also when the client leaves half-way (its database connection and
    temporary files go with it)."""
    loop = asyncio.get_running_loop()
    try:
        while (piece := await loop.run_in_executor(exports, next, body, None)) is not None:
            yield piece
    finally:
        # not awaited: a cancelled response must not wait, and the one thread runs the
        # close after the piece it may still be making
        exports.submit(body.close)


def _stream(
    request: Request, body: Iterator[bytes], media_type: str, filename: str
) -> StreamingResponse:
    return StreamingResponse(
        in_export_thread(body, request.app.state.exports),
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get("/{session_id}/samples.csv")
async def export_csv(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> StreamingResponse:
    """One row per tick, ordered by tick (columns in ``backend/storage/export.py``)."""
    row = await _exportable(session_id, user, db, registry)
    perception, actuation = platform_spaces(row.platform)
    body = iter_csv(request.app.state.engine, row.id, perception.names, actuation.names)
    return _stream(request, body, "text/csv", f"session-{session_id}.csv")


@router.get("/{session_id}/samples.parquet")
async def export_parquet(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> StreamingResponse:
    """The log as one Parquet file (schema in ``backend/storage/dataset.py``), written a
    row group at a time as it is read."""
    row = await _exportable(session_id, user, db, registry)
    perception, actuation = platform_spaces(row.platform)
    body = iter_parquet(request.app.state.engine, row.id, perception.names, actuation.names)
    return _stream(request, body, "application/vnd.apache.parquet", f"session-{session_id}.parquet")


def _iter_lerobot_zip(engine: Engine, row: PlaySession, fps: int) -> Iterator[bytes]:
    """The zipped dataset, built on disk on the first ``next`` and sent in pieces; the
    temporary directory goes when the iterator ends or is closed (client gone)."""
    perception, actuation = platform_spaces(row.platform)
    tmp = Path(tempfile.mkdtemp(prefix="rgame-lerobot-"))
    try:
        root = tmp / "dataset"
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
        archive = tmp / "dataset.zip"
        with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as z:
            for path in sorted(root.rglob("*")):
                if path.is_file():
                    z.write(path, path.relative_to(root).as_posix())
        with archive.open("rb") as f:
            while chunk := f.read(FILE_CHUNK):
                yield chunk
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@router.get("/{session_id}/lerobot.zip")
async def export_lerobot(
    session_id: str, request: Request, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> StreamingResponse:
    """The session as a LeRobotDataset v3 (zip of ``meta/`` and ``data/``)."""
    row = await _exportable(session_id, user, db, registry)
    fps = request.app.state.settings.tick_hz
    body = _iter_lerobot_zip(request.app.state.engine, row, fps)
    return _stream(request, body, "application/zip", f"session-{session_id}.zip")
