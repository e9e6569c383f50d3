"""The crowd trainer as a worker process of the server (``RGAME_CROWD_TRAINER=true``).

:class:`CrowdWorkerProcess` starts ``python -m backend.crowd`` when the app starts, with
the app's settings in its environment (``DATABASE_URL`` and every ``crowd_*`` field as
``RGAME_CROWD_*``) and a lease name of its own that survives restarts (so a restarted
worker takes its lease back at once instead of waiting for it to lapse); it restarts the
worker if it dies (after 1 s, doubling up to a minute while it keeps dying within a
minute of starting), and stops it at shutdown: SIGTERM, then SIGKILL if it has not exited
within ``stop_seconds`` (a field test in progress is then cut short and resumed by the next
start). All of it is asyncio subprocess handling: the training itself never touches the
server's event loop or its GIL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import sys
import time
from typing import Any

from backend.core.config import REPO_ROOT, Settings

log = logging.getLogger(__name__)

RESTART_MIN_S = 1.0
RESTART_MAX_S = 60.0
HEALTHY_AFTER_S = 60.0


def worker_env(settings: Settings) -> dict[str, str]:
    """The child's environment: ours, plus the database and the crowd settings."""
    env = dict(os.environ)
    env["DATABASE_URL"] = settings.database_url
    for name, value in settings.model_dump(mode="json").items():
        if not name.startswith("crowd_"):
            continue
        key = f"RGAME_{name.upper()}"
        if value is None:
            env.pop(key, None)  # the default (None for every optional crowd setting)
        else:
            env[key] = value if isinstance(value, str) else json.dumps(value)
    return env


class CrowdWorkerProcess:
    """Starts, watches, restarts and stops the trainer's process (module docstring)."""

    def __init__(self, settings: Settings, *, stop_seconds: float = 5.0) -> None:
        self.settings = settings
        self.stop_seconds = stop_seconds
        self.holder = f"{socket.gethostname()}:{settings.replica_id or 'app'}:{os.getpid()}"
        self.restarts = 0
        self.last_exit: int | None = None
        self._proc: asyncio.subprocess.Process | None = None
        self._task: asyncio.Task[None] | None = None
        self._stopping = False

    @property
    def pid(self) -> int | None:
        p = self._proc
        return None if p is None or p.returncode is not None else p.pid

    def status(self) -> dict[str, Any]:
        return {
            "running": self.pid is not None,
            "pid": self.pid,
            "restarts": self.restarts,
            "last_exit": self.last_exit,
            "holder": self.holder,
        }

    async def start(self) -> None:
        await self._spawn()
        self._task = asyncio.create_task(self._watch(), name="crowd-worker-watch")

    async def _spawn(self) -> None:
        self._proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "backend.crowd",
            "--holder",
            self.holder,
            cwd=REPO_ROOT,
            env=worker_env(self.settings),
        )
        log.info("crowd trainer started (pid %d)", self._proc.pid)

    async def _watch(self) -> None:
        delay = RESTART_MIN_S
        while not self._stopping:
            assert self._proc is not None
            started = time.monotonic()
            code = await self._proc.wait()
            self.last_exit = code
            if self._stopping:
                return
            delay = RESTART_MIN_S if time.monotonic() - started > HEALTHY_AFTER_S else delay
            log.warning("crowd trainer exited with %s; restarting in %.0f s", code, delay)
            await asyncio.sleep(delay)
            delay = min(2 * delay, RESTART_MAX_S)
            if not self._stopping:
                self.restarts += 1
                await self._spawn()

    async def stop(self) -> None:
        """SIGTERM, then SIGKILL after ``stop_seconds``; waits for the process to exit."""
        self._stopping = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        p = self._proc
        if p is None or p.returncode is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            p.terminate()
        try:
            await asyncio.wait_for(p.wait(), self.stop_seconds)
        except TimeoutError:
            log.warning("crowd trainer did not stop in %.0f s; killing it", self.stop_seconds)
            with contextlib.suppress(ProcessLookupError):
                p.kill()
            await p.wait()
        self.last_exit = p.returncode
