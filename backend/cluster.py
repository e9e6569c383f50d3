"""``python -m backend.cluster``: the sharded service on one machine.

One event loop per core for the live sessions, and none of them shared with the dashboard:

- ``--shards N`` session processes (``RGAME_ROLE=sessions``, replica ids ``s1`` … ``sN``;
  default one per core). A session lives in the shard that created it, and its id starts
  with the shard's id (``s2-3f…``), which the proxy routes by;
- one API-only process (``RGAME_ROLE=api``, replica id ``api``): the admin dashboard,
  exports, studies, crowd, accounts; it refuses to host a live session. It runs at the
  lowest CPU priority there is (``--api-priority idle``, Linux's ``SCHED_IDLE``: it gets only
  the cycles the shards leave, and a shard waking for a tick preempts it at once; ``nice``
  is ``--api-nice`` instead, default 10): separate processes no longer share a GIL, but they
  share the cores, and a CSV export or a reliability estimate must yield the core to a tick
  that is due, not the other way round. The session capacity leaves a share of the cores
  free, so the API process is slowed by live sessions, never stopped. The tick path — the
  shards and nginx, which relays their websockets — runs at ``--tick-nice`` (default -5,
  where the launcher may raise priorities: root or ``CAP_SYS_NICE``; else 0, and it says
  so): the kernel's scheduler lets a waking task of a heavier weight preempt sooner, so a
  tick that is due does not wait out the slice of the proxy relaying an export or of a
  client on the same machine;
- nginx on ``HOST``:``PORT`` with ``deploy/nginx.conf`` unchanged and the upstream file of
  this layout (:func:`backend.proxy.replicas_conf`), in ``--run-dir`` (default
  ``var/cluster``) next to every process's log.

The launcher migrates the database first (``alembic upgrade head``, then the coming months'
partitions on PostgreSQL), so the processes never race to migrate; then it starts the app
processes on free loopback ports, waits until each answers ``/api/health``, starts nginx,
and prints one line ``rgame cluster ready {json}`` (the proxy's URL and every process's
pid). It stops them all together: on SIGTERM or SIGINT, or when any of them exits, the app
processes get SIGTERM at once (each drains its sessions, ``shutdown_drain_seconds``), then
nginx, and whatever has not exited after ``--stop-timeout`` seconds is killed. Children
are in their own process group (a Ctrl-C reaches the launcher only, which stops them in
that order) and get SIGTERM from the kernel if the launcher dies without stopping them
(``PR_SET_PDEATHSIG``).

SQLite works for a few processes (WAL, a 5 s busy timeout: ``backend/core/db.py``; each
process's writer commits a batch about once a second); PostgreSQL is the production choice
(``DATABASE_URL``). ``make run-sharded`` runs this with the built frontend.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from backend.core.config import REPO_ROOT, get_settings, uvicorn_ws_args
from backend.local_server import free_port, stop_process, wait_or_kill
from backend.proxy import nginx_command, wait_listening, write_prefix

READY = "rgame cluster ready "
API_ID = "api"
PR_SET_PDEATHSIG = 1


def _child_setup(nice: int, idle: bool = False) -> Callable[[], None]:
    def setup() -> None:  # pragma: no cover - runs in the child before exec
        """SIGTERM when the launcher dies; a lower CPU priority (threads and child
        processes inherit it): ``SCHED_IDLE`` if ``idle`` (niceness ``nice`` where the
        kernel has no such policy), else niceness ``nice``."""
        with suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if idle:
            try:
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
                return
            except (OSError, AttributeError):
                pass
        if nice:
            with suppress(OSError):  # a negative niceness needs the privilege
                os.nice(nice)

    return setup


API_PRIORITIES = ("idle", "nice")


@dataclass
class Member:
    """One process of the cluster."""

    name: str
    role: str
    port: int
    log: Path
    proc: subprocess.Popen[bytes]

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"


@dataclass
class Cluster:
    """N session shards, an API process and nginx (module docstring); :meth:`start`, then
    :meth:`stop` (also on any failure to start)."""

    shards: int
    database_url: str
    run_dir: Path
    host: str = "127.0.0.1"
    port: int = 8000
    env: Mapping[str, str] = field(default_factory=dict)
    uvicorn_args: tuple[str, ...] = ()
    start_timeout_s: float = 90.0
    api_priority: str = "idle"
    api_nice: int = 10
    tick_nice: int = -5
    members: list[Member] = field(default_factory=list)
    tick_priority_applied: bool = False
    nginx: Member | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.shards <= 64:
            raise ValueError("shards must be within [1, 64]")
        if not 0 <= self.api_nice <= 19:
            raise ValueError("api_nice must be within [0, 19]")
        if not -20 <= self.tick_nice <= 0:
            raise ValueError("tick_nice must be within [-20, 0]")
        if self.api_priority not in API_PRIORITIES:
            raise ValueError(f"api_priority must be one of {API_PRIORITIES}")

    @property
    def base(self) -> str:
        """The proxy's URL."""
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{shown}:{self.port}"

    def processes(self) -> dict[str, int]:
        """Every process's pid by name (``s1`` …, ``api``, ``nginx``)."""
        every = [*self.members, *([self.nginx] if self.nginx else [])]
        return {m.name: m.proc.pid for m in every}

    def _child_env(self, role: str, replica_id: str) -> dict[str, str]:
        return {
            **os.environ,
            **self.env,
            "DATABASE_URL": self.database_url,
            "RGAME_ROLE": role,
            "RGAME_REPLICA_ID": replica_id,
        }

    def migrate(self) -> None:
        """Bring the schema to head (and, on PostgreSQL, make the coming months'
        partitions) before any app process starts."""
        env = {**os.environ, **self.env, "DATABASE_URL": self.database_url}
        steps = [[sys.executable, "-m", "alembic", "upgrade", "head"]]
        if self.database_url.startswith("postgresql"):
            partitions = ["backend.storage.partitions", "--months-ahead", "3"]
            steps.append([sys.executable, "-m", *partitions])
        for cmd in steps:
            subprocess.run(cmd, cwd=REPO_ROOT, env=env, check=True, timeout=300)

    def _spawn(
        self, name: str, role: str, cmd: list[str], env: dict[str, str] | None, nice: int = 0,
        idle: bool = False,
    ) -> Member:  # fmt: skip
        log = self.run_dir / f"{name}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                cmd,
                cwd=REPO_ROOT,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                process_group=0,
                preexec_fn=_child_setup(nice, idle),
            )
        return Member(name, role, 0, log, proc)

    def _check_tick_priority(self) -> bool:
        """Whether the shards and nginx got ``tick_nice`` (it needs the privilege)."""
        tick = [m for m in self.members if m.role == "sessions"] + [self.nginx]
        got = {os.getpriority(os.PRIO_PROCESS, m.proc.pid) for m in tick if m is not None}
        if got != {self.tick_nice}:
            print(
                f"note: the shards and nginx run at niceness {sorted(got)}, not "
                f"{self.tick_nice} (raising a priority needs root or CAP_SYS_NICE)",
                flush=True,
            )
            return False
        return True

    def start(self) -> None:
        """Migrate, start the app processes and nginx, return when all answer."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.migrate()
        try:
            roles = [(f"s{i + 1}", "sessions") for i in range(self.shards)] + [(API_ID, "api")]
            for name, role in roles:
                port = free_port()
                cmd = [
                    sys.executable, "-m", "uvicorn", "backend.main:app",
                    "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
                    *uvicorn_ws_args(), *self.uvicorn_args,
                ]  # fmt: skip
                api = role == "api"
                member = self._spawn(
                    name, role, cmd, self._child_env(role, name),
                    nice=self.api_nice if api else self.tick_nice,
                    idle=api and self.api_priority == "idle",
                )  # fmt: skip
                member.port = port
                self.members.append(member)
            deadline = time.monotonic() + self.start_timeout_s
            for m in self.members:
                self._wait_healthy(m, deadline)
            shards = [(m.name, m.address) for m in self.members if m.role == "sessions"]
            api = [(m.name, m.address) for m in self.members if m.role == "api"]
            prefix = self.run_dir / "nginx"
            write_prefix(prefix, shards, self.port, api=api, host=self.host)
            self.nginx = self._spawn(
                "nginx", "proxy", nginx_command(prefix), None, nice=self.tick_nice
            )
            self.tick_priority_applied = self._check_tick_priority()
            self.nginx.port = self.port
            wait_listening(self.port, self.nginx.proc, 20, self.nginx.log, self.host)
        except BaseException:
            self.stop()
            raise

    def _wait_healthy(self, m: Member, deadline: float) -> None:
        url = f"http://{m.address}/api/health"
        while True:
            try:
                with urllib.request.urlopen(url, timeout=2) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if m.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{m.name} did not start: {m.log.read_text()[-4000:]}")
            time.sleep(0.2)

    def exited(self) -> Member | None:
        """A process of the cluster that has exited, if any."""
        every = [*self.members, *([self.nginx] if self.nginx else [])]
        return next((m for m in every if m.proc.poll() is not None), None)

    def stop(self, timeout_s: float = 25.0) -> dict[str, int | None]:
        """SIGTERM every app process at once (they drain in parallel), then nginx; kill
        what is left after ``timeout_s``. Returns each process's exit code."""
        deadline = time.monotonic() + timeout_s
        for m in self.members:
            _signal(m.proc, signal.SIGTERM)
        for m in self.members:
            wait_or_kill(m.proc, deadline - time.monotonic())
        if self.nginx is not None:
            stop_process(self.nginx.proc, 10)
        every = [*self.members, *([self.nginx] if self.nginx else [])]
        return {m.name: m.proc.returncode for m in every}


def _signal(proc: subprocess.Popen[bytes], sig: int) -> None:
    if proc.poll() is None:
        with suppress(ProcessLookupError):
            proc.send_signal(sig)


def wait_ready(log: Path, proc: subprocess.Popen[Any], timeout_s: float) -> dict[str, Any]:
    """The object of the ``rgame cluster ready`` line a launcher (``proc``, writing
    ``log``) prints; RuntimeError with the log's tail if it exits or ``timeout_s`` passes
    first."""
    deadline = time.monotonic() + timeout_s
    while True:
        ready = [ln for ln in log.read_text().splitlines() if ln.startswith(READY)]
        if ready:
            return json.loads(ready[0].removeprefix(READY))
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the cluster did not start: {log.read_text()[-4000:]}")
        time.sleep(0.2)


@contextmanager
def cluster(**kwargs: Any) -> Iterator[Cluster]:
    """A started :class:`Cluster` (keyword arguments: its fields), stopped at the end."""
    c = Cluster(**kwargs)
    c.start()
    try:
        yield c
    finally:
        c.stop()


def main(argv: list[str] | None = None) -> int:
    cfg = get_settings()
    ap = argparse.ArgumentParser(prog="python -m backend.cluster", description=__doc__)
    ap.add_argument("--shards", type=int, default=os.cpu_count() or 1, help="session processes")
    ap.add_argument("--host", default=cfg.host, help="the proxy's address (HOST)")
    ap.add_argument("--port", type=int, default=cfg.port, help="the proxy's port (PORT)")
    ap.add_argument("--database-url", default=cfg.database_url, help="(DATABASE_URL)")
    ap.add_argument("--run-dir", type=Path, default=REPO_ROOT / "var" / "cluster")
    ap.add_argument("--stop-timeout", type=float, default=25.0)
    ap.add_argument(
        "--api-priority", choices=API_PRIORITIES, default="idle",
        help="the API process's CPU priority: SCHED_IDLE, or niceness --api-nice",
    )  # fmt: skip
    ap.add_argument("--api-nice", type=int, default=10, help="the API process's niceness (0-19)")
    ap.add_argument(
        "--tick-nice", type=int, default=-5,
        help="the shards' and nginx's niceness (-20-0; below 0 needs root or CAP_SYS_NICE)",
    )  # fmt: skip
    ap.add_argument(
        "--uvicorn-arg", action="append", default=[], help="passed to every app process"
    )
    args = ap.parse_args(argv)
    stopping: list[int] = []

    def on_signal(sig: int, _frame: FrameType | None) -> None:
        stopping.append(sig)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    c = Cluster(
        shards=args.shards,
        database_url=args.database_url,
        run_dir=args.run_dir,
        host=args.host,
        port=args.port,
        uvicorn_args=tuple(args.uvicorn_arg),
        api_priority=args.api_priority,
        api_nice=args.api_nice,
        tick_nice=args.tick_nice,
        # the secret must be one for all: a token from one process is checked by another
        env={"SECRET_KEY": cfg.secret_key.get_secret_value()},
    )
    c.start()
    ready = {"base": c.base, "processes": c.processes(), "run_dir": str(args.run_dir)}
    print(READY + json.dumps(ready), flush=True)
    print(f"RGame ({args.shards} session shards + API) on {c.base}/", flush=True)
    code = 0
    while not stopping:
        gone = c.exited()
        if gone is not None:
            print(f"{gone.name} exited ({gone.proc.returncode}): stopping all", flush=True)
            code = 1
            break
        time.sleep(0.2)
    codes = c.stop(args.stop_timeout)
    print("rgame cluster stopped " + json.dumps(codes), flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
