"""App factory and lifespan.

The lifespan creates the database engine, the shared sample writer and the session
registry, bootstraps an admin account when none exists, and starts the crowd trainer's
worker process when ``crowd_trainer`` is on (``backend/crowd/process.py``); on shutdown
the trainer is stopped, the registry ends every live session and the writer flushes every
buffered tick. ``make run`` migrates with
``alembic upgrade head``; a database found behind the head revision at start-up (a fresh
checkout, the default SQLite file) is upgraded here too, so the app never runs on a stale
schema.

Graceful drain. uvicorn, on SIGTERM or SIGINT, first closes every websocket (code 1012)
and only then runs the lifespan shutdown, so clients would never hear why. Under uvicorn
(the app's lifespan runs in the main thread) :class:`DrainOnSignal` therefore wraps
uvicorn's signal handlers: the first signal starts :meth:`SessionRegistry.drain` while
uvicorn still serves (sessions end, learners are saved as policies, clients get a
``server_shutting_down`` error, new sessions and joins are refused), and when it is done
— within ``shutdown_drain_seconds`` — the signal is handed to uvicorn, which stops as
usual; its lifespan shutdown then closes the writer. A second SIGINT during the drain is
handed on at once (uvicorn's own "press Ctrl-C again" force quit); a repeated SIGTERM is
ignored (``timeout`` sends it to the process, then to its whole group).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gc
import logging
import signal
import threading
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from types import FrameType
from typing import Any

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import sessionmaker
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.types import Scope

import backend.blas_threads  # noqa: F401 - before anything loads numpy
from backend import __version__
from backend.api.accounts import ensure_admin
from backend.api.body_limit import BodyLimit
from backend.api.errors import admission_refused
from backend.api.evaluations import EvaluationRunner
from backend.api.finite_json import FiniteJson
from backend.api.main import api_router
from backend.api.rate_limits import AuthRateLimits
from backend.api.routes.participate import end_requested_session
from backend.api.study_exports import StudyExportRunner
from backend.api.watch import WatchRunner
from backend.core.config import REPO_ROOT, Settings, get_settings
from backend.core.db import make_engine
from backend.core.heap_trim import HeapTrimmer
from backend.crowd.process import CrowdWorkerProcess
from backend.learners import kinds
from backend.sessions.consolidation import ConsolidationSlots
from backend.sessions.registry import AdmissionError, SessionRegistry
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.writer import SampleWriter, is_transient

log = logging.getLogger(__name__)
ALEMBIC_INI = REPO_ROOT / "alembic.ini"
FRONTEND_DIST = REPO_ROOT / "frontend" / "dist"


class SpaStaticFiles(StaticFiles):
    """The built frontend; a path that is no file gets ``index.html`` (client-side routes),
    or ``participate.html`` under ``/s/`` (a crowd study's link, ``/s/<slug>``), except
    under ``/api`` and ``/ws``, whose unknown paths stay 404."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        try:
            return await super().get_response(path, scope)
        except StarletteHTTPException as exc:
            first = path.split("/", 1)[0]
            if exc.status_code != 404 or first in ("api", "ws"):
                raise
            page = "participate.html" if first == "s" else "index.html"
            return await super().get_response(page, scope)


def migrate_if_behind(engine: Engine) -> bool:
    """Upgrade the schema to head if it is behind; returns whether it ran."""
    if not ALEMBIC_INI.exists():
        return False
    cfg = Config(str(ALEMBIC_INI))
    cfg.attributes["configure_logger"] = False
    head = ScriptDirectory.from_config(cfg).get_current_head()
    with engine.connect() as conn:
        current = MigrationContext.configure(conn).get_current_revision()
    if current == head:
        return False
    log.warning("database at revision %s, upgrading to %s", current, head)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "head")
    return True


DRAIN_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class DrainOnSignal:
    """Drain the registry on SIGTERM/SIGINT before the server's own handler runs (module
    docstring). :meth:`install` does nothing outside the main thread or when the signals
    have no Python handler to hand on to (then the lifespan shutdown still drains)."""

    def __init__(self, registry: SessionRegistry) -> None:
        self.registry = registry
        self._prev: dict[int, Callable[[int, FrameType | None], Any]] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self.signalled = False

    def install(self) -> bool:
        if threading.current_thread() is not threading.main_thread():
            return False
        self._loop = asyncio.get_running_loop()
        for sig in DRAIN_SIGNALS:
            prev = signal.getsignal(sig)
            if callable(prev):
                self._prev[sig] = prev
                signal.signal(sig, self._handle)
        return bool(self._prev)

    def uninstall(self) -> None:
        for sig, prev in self._prev.items():
            if signal.getsignal(sig) == self._handle:
                signal.signal(sig, prev)
        self._prev.clear()

    def _handle(self, sig: int, frame: FrameType | None) -> None:
        if self.signalled:
            # Ctrl-C again: stop now. A repeated SIGTERM is not a second request: `timeout`
            # and other supervisors signal the process and then its whole group.
            if sig == signal.SIGINT:
                self._forward(sig, frame)
            return
        self.signalled = True
        log.warning("signal %s: draining before shutdown", signal.Signals(sig).name)
        assert self._loop is not None
        self._loop.call_soon_threadsafe(self._start, sig)

    def _start(self, sig: int) -> None:
        self._task = asyncio.get_running_loop().create_task(self._drain_then_forward(sig))

    async def _drain_then_forward(self, sig: int) -> None:
        try:
            await self.registry.drain()
        except Exception:
            log.exception("the drain failed; shutting down anyway")
        finally:
            self._forward(sig, None)

    def _forward(self, sig: int, frame: FrameType | None) -> None:
        prev = self._prev.get(sig)
        if prev is not None:
            prev(sig, frame)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The RGame app; ``settings`` default to :func:`get_settings` (the environment)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or get_settings()
        engine = make_engine(cfg.database_url)
        migrate_if_behind(engine)
        writer = SampleWriter(
            engine,
            batch_size=cfg.write_batch_size,
            flush_interval=cfg.write_interval_seconds,
            max_pending=cfg.write_max_pending_rows,
            max_backlog_seconds=cfg.write_max_backlog_seconds,
            process=cfg.write_sqlite_process,
        )
        registry = SessionRegistry(
            engine,
            writer,
            tick_hz=cfg.tick_hz,
            grace_seconds=cfg.reconnect_grace_seconds,
            process_kinds=cfg.learner_process_kinds,
            consolidation=ConsolidationSlots(
                cfg.consolidate_every_pairs,
                cfg.max_consolidations,
                idle_seconds=cfg.consolidate_idle_seconds,
            ),
            idle_end_seconds=cfg.idle_end_seconds,
            drain_seconds=cfg.shutdown_drain_seconds,
            replica_id=cfg.replica_id,
            sessions_per_account={
                "guest": cfg.sessions_per_guest,
                "registered": cfg.sessions_per_registered,
                "admin": cfg.sessions_per_admin,
            },
            capacity=cfg.session_capacity,
            retry_after_seconds=cfg.admission_retry_seconds,
            hosts_sessions=cfg.role != "api",
            switch_interval=cfg.gil_switch_ms / 1000,
            # another process may serve this one's sessions to the dashboard
            publish_snapshots=cfg.live_snapshots and bool(cfg.replica_id) and cfg.role != "api",
        )
        app.state.settings = cfg
        app.state.engine = engine
        app.state.sessionmaker = sessionmaker(engine, expire_on_commit=False)
        app.state.registry = registry
        # A session another process asked to end (e.g. a researcher's "end their trial" on
        # the API process) ends here with its trial's outcome recorded.
        registry.on_end_request = functools.partial(
            end_requested_session, app.state.sessionmaker, registry
        )
        app.state.evaluations = EvaluationRunner()
        app.state.study_exports = StudyExportRunner(engine)
        app.state.watches = WatchRunner()
        # Dataset exports are made here, one piece at a time (backend/api/routes/samples.py)
        app.state.exports = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rgame-export")
        app.state.rate_limits = AuthRateLimits.from_settings(cfg)
        with app.state.sessionmaker() as db:
            ensure_admin(db, cfg)
        # Built now, while no session ticks: FastAPI builds the schema on the first
        # /openapi.json or /docs, inside its async route, and that takes 0.1-0.2 s.
        app.openapi()
        await registry.start()
        # A session shard leaves the trainer's CPU to the API process (docs/scaling.md).
        crowd = CrowdWorkerProcess(cfg) if cfg.crowd_trainer and cfg.role != "sessions" else None
        app.state.crowd_worker = crowd
        if crowd is not None:  # after the migration: the trainer needs the schema at head
            await crowd.start()
        drain = DrainOnSignal(registry)
        drain.install()
        if cfg.gc_freeze:
            # Collect first so start-up garbage is not frozen with the live objects; the
            # collection after the freeze resets CPython's count of long-lived objects
            # (kept from the last full collection) to what is left outside the permanent
            # generation, or the next full collection would still wait for ≈ 40 k new ones.
            gc.collect()
            gc.freeze()
            gc.collect()
        trimmer = (
            HeapTrimmer(cfg.malloc_trim_seconds, collect=cfg.gc_freeze)
            if cfg.malloc_trim_seconds > 0
            else None
        )
        app.state.heap_trimmer = trimmer
        trim_task = asyncio.create_task(trimmer.run()) if trimmer is not None else None
        try:
            yield
        finally:
            if trim_task is not None:
                trim_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await trim_task
            drain.uninstall()
            if crowd is not None:
                await crowd.stop()
            await registry.shutdown()
            app.state.study_exports.close()
            app.state.exports.shutdown(wait=False, cancel_futures=True)
            engine.dispose()
            if cfg.gc_freeze:
                gc.unfreeze()

    app = FastAPI(title="RGame", version=__version__, lifespan=lifespan)

    def max_body_bytes() -> int:  # the lifespan's settings once it has run
        cfg = getattr(app.state, "settings", None) or settings or get_settings()
        return cfg.max_body_bytes

    # Request bodies: bounded before anything reads them (413), then no NaN / Infinity in
    # JSON (422). The last added is the outermost.
    app.add_middleware(FiniteJson)
    app.add_middleware(BodyLimit, max_bytes=max_body_bytes)
    app.add_exception_handler(AdmissionError, admission_refused)  # 429 / 503, Retry-After

    @app.get("/api/health")
    async def health() -> dict[str, Any]:
        """``status`` "ok", or "degraded" while database writes fail (``storage``: the
        registry's storage status). Always HTTP 200: the process serves either way. On the
        event loop, where the registry's sessions change, so it reads them consistently."""
        registry: SessionRegistry | None = getattr(app.state, "registry", None)
        storage = None if registry is None else registry.storage_status()
        ok = storage is None or storage["ok"]
        return {
            "status": "ok" if ok else "degraded",
            "version": __version__,
            "storage": storage,
            # which process answered (several replicas behind a proxy: docs/scaling.md)
            "replica": app.state.settings.replica_id if hasattr(app.state, "settings") else "",
            "role": app.state.settings.role if hasattr(app.state, "settings") else "all",
        }

    @app.exception_handler(SQLAlchemyError)
    async def database_error(request: Request, exc: SQLAlchemyError) -> JSONResponse:
        # An outage is the client's to retry (503); anything else stays a server error.
        if not is_transient(exc):
            raise exc
        log.warning("%s %s: database unavailable: %s", request.method, request.url.path, exc)
        return JSONResponse(
            {"detail": "the database is unavailable; try again shortly"},
            status_code=503,
            headers={"Retry-After": "1"},
        )

    @app.get("/api/platforms/aibo")
    def aibo_spaces() -> dict[str, object]:
        return {
            "perception": AIBO_PERCEPTION.describe(),
            "actuation": AIBO_ACTUATION.describe(),
        }

    @app.get("/api/learners")
    def learner_kinds() -> list[str]:
        return kinds()

    app.include_router(api_router)
    # Mounted last so every API and websocket route matches first (make run builds dist/).
    if (FRONTEND_DIST / "index.html").is_file():
        app.mount("/", SpaStaticFiles(directory=FRONTEND_DIST, html=True), name="frontend")
    return app


app = create_app()
