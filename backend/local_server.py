"""The real RGame server in a child process on a free loopback port: what the research
protocols that need the whole service (the crowd protocol), the benches and the tests start.

The server runs under ``timeout`` so it stops by itself even if the caller is killed; on
exit it gets SIGTERM first (a graceful drain: sessions end and the writer flushes), then
SIGKILL if it does not stop in time.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from backend.core.config import uvicorn_ws_args

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_or_kill(proc: subprocess.Popen[Any], timeout_s: float, kill_wait_s: float = 10) -> None:
    """Wait up to ``timeout_s`` for ``proc`` to exit, then SIGKILL and reap it."""
    try:
        proc.wait(timeout=max(0.1, timeout_s))
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=kill_wait_s)


def stop_process(proc: subprocess.Popen[Any], timeout_s: float) -> None:
    """SIGTERM ``proc`` if it still runs (a graceful stop), then :func:`wait_or_kill`."""
    if proc.poll() is None:
        with suppress(ProcessLookupError):
            proc.terminate()
    wait_or_kill(proc, timeout_s)


@dataclass(frozen=True)
class LocalServer:
    """A started server: its base URL, the pid of its ``timeout`` wrapper (whose
    descendants are uvicorn and its learner processes) and its log file."""

    base: str
    pid: int
    log: Path


@contextmanager
def local_server(
    database_url: str,
    log_path: Path,
    *,
    env: dict[str, str] | None = None,
    lifetime_s: float = 120,
    uvicorn_args: Sequence[str] = (),
    start_timeout_s: float = 60,
) -> Iterator[LocalServer]:
    """Run ``uvicorn backend.main:app`` on ``database_url`` (already migrated) until the
    ``with`` block ends; ``env`` adds settings (secret key, admin account, ...)."""
    port = free_port()
    full_env = {**os.environ, "DATABASE_URL": database_url, **(env or {})}
    cmd = [
        "timeout", str(int(lifetime_s)),
        sys.executable, "-m", "uvicorn", "backend.main:app",
        "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
        *uvicorn_ws_args(), *uvicorn_args,
    ]  # fmt: skip
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=REPO, env=full_env, stdout=log, stderr=subprocess.STDOUT)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + start_timeout_s
            while True:
                try:
                    with urllib.request.urlopen(f"{base}/api/health", timeout=2) as r:
                        if r.status == 200:
                            break
                except OSError:
                    pass
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"server did not start: {log_path.read_text()}")
                time.sleep(0.2)
            yield LocalServer(base, proc.pid, log_path)
        finally:
            stop_process(proc, 30)
