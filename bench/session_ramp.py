"""Ramps of live bot sessions against a real server, shared by ``bench.service`` and
``bench.load``.

:func:`serve` starts ``uvicorn backend.main:app`` in a subprocess (``backend.local_server``)
on a migrated database: a fresh SQLite file, or any URL (a throw-away PostgreSQL database
from :func:`throwaway_postgres`). :func:`run_step` runs ``n`` headless bots
(:mod:`backend.bots`, public protocol only; in this process, or in the worker processes of
a :class:`~bench.bot_pool.BotPool`) for a few seconds and reads, near the end, every
session's live status twice (``GET /api/sessions/{id}``, spread out), the server
process tree's CPU time and memory (:mod:`bench.process_tree`) and, with a
:class:`SampleCounter`, the ``samples`` rows committed between the two probes. A step
*holds* when the pooled tick lateness of all its sessions' last 90 ticks has p99 ≤ 5 ms
(at most 1 % later), every session ticked at ≥ 28.5 Hz between the probes and no bot saw
an error. :func:`ramp` runs steps of growing size until one fails twice.
"""

from __future__ import annotations

import asyncio
import importlib.util
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, func, select

from backend.bots import BotConfig, BotResult, rest, run_bots
from backend.cluster import wait_ready
from backend.local_server import LocalServer, free_port, local_server, stop_process
from backend.storage.models import SampleRecord
from bench.bot_pool import BotPool
from bench.process_tree import (
    cpu_seconds,
    descendants,
    tree_cpu_by_kind,
    tree_cpu_seconds,
    tree_memory,
)

REPO = Path(__file__).resolve().parents[1]
LATENESS_P99_MS = 5.0  # a step holds when the pooled tick lateness p99 is within this
MIN_TICK_HZ = 28.5  # the rate between probes carries ±0.5 Hz of HTTP probe jitter
SERVER_LIFETIME_S = 600  # the server stops by itself even if this process is killed
SERVER_ENV = {
    "SECRET_KEY": "bench-service-secret-0123456789abcdef",
    "RGAME_ADMIN_USERNAME": "admin",
    "RGAME_ADMIN_PASSWORD": "bench-admin-password",
    # every bot's guest account comes from this one address: a capacity ramp must not be
    # held up by the per-address sign-up limit (backend/api/rate_limits.py)
    "RGAME_RATE_LIMIT_GUEST_IP": '{"burst": 100000, "per_minute": 100000}',
    # the ramp measures what the machine holds, which the capacity setting is derived from,
    # so it must not be stopped by that setting; a soak bot (one guest) starts session after
    # session, leaving some to end idle, beyond a guest's one live session
    "RGAME_SESSION_CAPACITY": "{}",
    "RGAME_SESSIONS_PER_GUEST": "none",
}
PROBE_END_S = 0.6  # the second probe this long before the bots stop


def migrate(url: str) -> str:
    """Upgrade the database at ``url`` to head; returns ``url``."""
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")
    return url


@contextmanager
def serve(
    tmp: Path,
    database_url: str | None = None,
    *,
    deflate: bool = False,
    env: dict[str, str] | None = None,
    lifetime_s: float = SERVER_LIFETIME_S,
) -> Iterator[LocalServer]:
    """A uvicorn server on ``database_url`` (default: a fresh SQLite file in ``tmp``),
    migrated here; ``env`` adds settings to :data:`SERVER_ENV`; ``deflate`` offers
    permessage-deflate (the product's default, ``ws_deflate``, does not)."""
    url = migrate(database_url or f"sqlite:///{tmp / 'service.db'}")
    args = ["--ws-per-message-deflate", "true" if deflate else "false"]
    with local_server(
        url,
        tmp / f"server-{time.monotonic_ns()}.log",
        env={**SERVER_ENV, **(env or {})},
        lifetime_s=lifetime_s,
        uvicorn_args=args,
    ) as server:
        yield server


@contextmanager
def serve_sharded(
    tmp: Path,
    shards: int,
    database_url: str | None = None,
    *,
    deflate: bool = False,
    env: dict[str, str] | None = None,
    lifetime_s: float = SERVER_LIFETIME_S,
    start_timeout_s: float = 120,
) -> Iterator[LocalServer]:
    """The sharded layout (``python -m backend.cluster``: ``shards`` session processes, an
    API-only process and nginx) on ``database_url`` (default: a fresh SQLite file in
    ``tmp``). The :class:`LocalServer` names the proxy's URL and the pid of the launcher's
    ``timeout`` wrapper, whose descendants are every process of the layout."""
    url = migrate(database_url or f"sqlite:///{tmp / f'sharded-{time.monotonic_ns()}.db'}")
    run_dir = tmp / f"cluster-{time.monotonic_ns()}"
    run_dir.mkdir(parents=True)
    log = run_dir / "launcher.log"
    cmd = [
        "timeout", str(int(lifetime_s)),
        sys.executable, "-m", "backend.cluster", "--shards", str(shards),
        "--host", "127.0.0.1", "--port", str(free_port()), "--database-url", url,
        "--run-dir", str(run_dir),
        "--uvicorn-arg=--ws-per-message-deflate", f"--uvicorn-arg={'true' if deflate else 'false'}",
    ]  # fmt: skip
    full_env = {**os.environ, **SERVER_ENV, **(env or {})}
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, env=full_env, stdout=out, stderr=subprocess.STDOUT)
        try:
            base = wait_ready(log, proc, start_timeout_s)["base"]
            yield LocalServer(base, proc.pid, log)
        finally:
            stop_process(proc, 45)  # timeout(1) passes SIGTERM on to the launcher


def db_servers() -> ModuleType:
    """``tests/db_servers.py`` (throw-away PostgreSQL servers), loaded by path: the tests
    directory is not a package."""
    if "db_servers" in sys.modules:
        return sys.modules["db_servers"]
    spec = importlib.util.spec_from_file_location("db_servers", REPO / "tests" / "db_servers.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def postgres_available() -> bool:
    mod = db_servers()
    return mod.postgres_bindir() is not None or bool(os.environ.get("RGAME_TEST_POSTGRES_URL"))


@contextmanager
def throwaway_postgres() -> Iterator[Any]:
    """A loopback PostgreSQL server for the run (``tests/db_servers.running_postgres``);
    its ``create_database(prefix)`` gives a fresh database URL."""
    with db_servers().running_postgres() as server:
        yield server


def postgres_pids(server: Any) -> list[int]:
    """The postmaster and its backends of a server :func:`throwaway_postgres` started
    (empty for an external one), for CPU and memory accounting."""
    root = getattr(server, "root", None)
    if root is None:
        return []
    try:
        pid = int((Path(root) / "data" / "postmaster.pid").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return []
    return [pid, *descendants(pid)]


class SampleCounter:
    """Counts the ``samples`` rows of the server's database (committed rows only)."""

    def __init__(self, url: str) -> None:
        self.engine: Engine = create_engine(url)

    def count(self) -> int:
        with self.engine.connect() as conn:
            return int(conn.scalar(select(func.count()).select_from(SampleRecord)) or 0)

    def logged_between(self, wall0: float, wall1: float) -> int:
        """Rows whose tick was applied between the two Unix times."""
        with self.engine.connect() as conn:
            q = select(func.count()).where(
                SampleRecord.wall_time >= wall0, SampleRecord.wall_time < wall1
            )
            return int(conn.scalar(q) or 0)

    def close(self) -> None:
        self.engine.dispose()


async def live_status(base: str, r: BotResult) -> dict[str, Any] | None:
    """A bot's session's ``live`` status, or None (not created yet, or gone)."""
    if r.session_id is None or r.token is None:
        return None
    try:
        out = await rest(f"{base}/api/sessions/{r.session_id}", token=r.token)
    except OSError:
        return None
    return out.get("live")


async def spread_statuses(
    base: str, bots: list[BotResult], over_s: float
) -> list[dict[str, Any] | None]:
    """Every bot's :func:`live_status`, one request at a time, the ``i``-th
    ``i * over_s / len(bots)`` seconds after the first. A burst of status requests would
    land on the server as one queue of threadpool work (GIL and CPU beside the ticks) and
    show in the very lateness and round trip it reads; spread out, the probe costs each
    session about one request's worth of interference."""
    out: list[dict[str, Any] | None] = []
    t0 = time.monotonic()
    step = over_s / max(1, len(bots))
    for i, r in enumerate(bots):
        await asyncio.sleep(max(0.0, t0 + i * step - time.monotonic()))
        out.append(await live_status(base, r))
    return out


def _pool(statuses: list[dict[str, Any]], key: str, stat: str) -> list[float]:
    return [s[key][stat] for s in statuses if s[key]["n"]]


def _pooled_over_pct(statuses: list[dict[str, Any]], key: str) -> float | None:
    """The pooled share (%) of every session's window over its budget."""
    n = sum(s[key]["n"] for s in statuses)
    over = sum(s[key].get("over_budget", 0) for s in statuses)
    return round(100 * over / n, 3) if n else None


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


async def run_step(
    base: str,
    pid: int,
    learner: str,
    n: int,
    seconds: float,
    seed: int,
    *,
    learning: bool = True,
    window_s: float = 3.3,
    spread_s: float = 1.0,
    counter: SampleCounter | None = None,
    extra_pids: Callable[[], list[int]] | None = None,
    pool: BotPool | None = None,
) -> dict[str, Any]:
    """Run ``n`` bots for ``seconds``; probe twice, ``window_s`` apart, each probe's
    requests spread over ``spread_s`` (:func:`spread_statuses`), the second probe ending
    :data:`PROBE_END_S` before the bots stop. The statuses' timing windows (the last 3 s)
    then cover the steady part of the step, after all bots joined, and, with ``window_s``
    over 3 s, not the first probe's requests.

    ``pid`` is the server's ``timeout`` wrapper; ``extra_pids`` (e.g. the database
    server's processes) are measured separately as ``db_*``. With ``pool`` the bots run in
    its worker processes (:class:`~bench.bot_pool.BotPool`), not on this event loop.
    """
    if seconds - window_s - spread_s - PROBE_END_S < 2.0:
        raise ValueError("a step needs at least 2 s before its first probe")
    cfg = BotConfig(
        url=base, controller="ugs", seconds=seconds, learner=learner, seed=seed, learning=learning
    )
    bots: list[BotResult] = []
    task = asyncio.create_task(
        pool.run(cfg, n, bots) if pool is not None else run_bots(cfg, n, results=bots)
    )

    def bots_cpu() -> float:
        return pool.cpu_seconds() if pool is not None else time.process_time()

    await asyncio.sleep(seconds - window_s - spread_s - PROBE_END_S)
    db_pids = extra_pids() if extra_pids else []
    rows1 = await asyncio.to_thread(counter.count) if counter else None
    t1, wall1, cpu1 = time.monotonic(), time.time(), tree_cpu_seconds(pid)
    kinds1, bots1 = tree_cpu_by_kind(pid), bots_cpu()
    db_cpu1 = _cpu(db_pids)
    before = await spread_statuses(base, bots, spread_s)
    await asyncio.sleep(max(0.0, t1 + window_s - time.monotonic()))
    t2, wall2, cpu2 = time.monotonic(), time.time(), tree_cpu_seconds(pid)
    kinds2, bots2 = tree_cpu_by_kind(pid), bots_cpu()
    db_cpu2 = _cpu(db_pids)
    mem = tree_memory(pid)
    rows2 = await asyncio.to_thread(counter.count) if counter else None
    found = await spread_statuses(base, bots, spread_s)  # session i: window_s after its first
    summary = await task
    statuses = [s for s in found if s]
    dt = t2 - t1
    pairs = [(a, b) for a, b in zip(before, found, strict=True) if a is not None and b is not None]
    rates = [(b["ticks"] - a["ticks"]) / dt for a, b in pairs]
    ticks_between = sum(b["ticks"] - a["ticks"] for a, b in pairs)
    late_p99 = _pool(statuses, "tick_lateness_ms", "p99")
    ticks = sum(s["tick_lateness_ms"]["n"] for s in statuses)
    late = sum(s["tick_lateness_ms"]["over_budget"] for s in statuses)
    cpu = None if cpu1 is None or cpu2 is None else cpu2 - cpu1
    db_cpu = None if db_cpu1 is None or db_cpu2 is None else db_cpu2 - db_cpu1
    ok = (
        len(late_p99) == n == len(rates)
        and late <= 0.01 * ticks  # pooled p99 of every session's ticks within the budget
        and min(rates) >= MIN_TICK_HZ
        and summary.errors == 0
    )
    out: dict[str, Any] = {
        "learner": learner,
        "learning": learning,
        "sessions": n,
        "ok": ok,
        "ticks_over_5ms_pct": round(100 * late / ticks, 2) if ticks else None,
        "lateness_p50_ms": _median(_pool(statuses, "tick_lateness_ms", "p50")),
        "lateness_p99_ms_worst": max(late_p99, default=None),
        "lateness_p99_ms_median": _median(late_p99),
        "rtt_p50_ms": _median(_pool(statuses, "frame_rtt_ms", "p50")),
        "rtt_p99_ms": max(_pool(statuses, "frame_rtt_ms", "p99"), default=None),
        "rtt_p99_ms_median": _median(_pool(statuses, "frame_rtt_ms", "p99")),
        "rtt_over_5ms_pct": _pooled_over_pct(statuses, "frame_rtt_ms"),
        "client_frame_to_ack_p50_ms": summary.lag_p50_ms,
        "client_frame_to_ack_p99_ms": summary.lag_p99_ms,
        "min_ticks_per_s": round(min(rates), 2) if rates else None,
        "ticks_per_s": round(ticks_between / dt, 1),
        "overruns": sum(s["overruns"] for s in statuses),
        "server_cpu_ms_per_tick": (
            round(1000 * cpu / ticks_between, 3) if cpu is not None and ticks_between else None
        ),
        "server_cpu_cores": None if cpu is None else round(cpu / dt, 3),
        "cpu_core_pct_per_session": None if cpu is None else round(100 * cpu / dt / n, 2),
        "db_cpu_cores": None if db_cpu is None else round(db_cpu / dt, 3),
        # where the server's CPU went (app processes by role, learner workers, nginx), and
        # the bots' own (their worker processes, or this one: they share the machine)
        "server_cpu_cores_by_kind": {
            k: round((kinds2[k] - kinds1.get(k, 0.0)) / dt, 3) for k in sorted(kinds2)
        },
        "bots_cpu_cores": round((bots2 - bots1) / dt, 3),
        "server_processes": mem.processes,
        "server_rss_mb": round(mem.rss_mb, 1),
        "server_pss_mb": None if mem.pss_mb is None else round(mem.pss_mb, 1),
        "learner_updates": sum(s["learner_updates"] for s in statuses),
        "inline_sessions": sum(bool(s.get("inline")) for s in statuses),
        "work_ms_median": _median([s["work_ms"] for s in statuses]),
        "errors": summary.errors,
        "window_s": round(dt, 2),
        "probe_wall": (wall1, wall2),
    }
    if rows1 is not None and rows2 is not None:
        out["samples_committed_per_s"] = round((rows2 - rows1) / dt, 1)
    return out


def _cpu(pids: list[int]) -> float | None:
    return cpu_seconds(pids) if pids else None


async def ramp(
    base: str,
    pid: int,
    learner: str,
    steps: tuple[int, ...],
    seconds: float,
    *,
    show: Callable[[dict[str, Any], dict[str, Any] | None], None],
    learning: bool = True,
    window_s: float = 3.3,
    counter: SampleCounter | None = None,
    extra_pids: Callable[[], list[int]] | None = None,
    settle_s: float = 1.0,
    stop_on_failure: bool = True,
    pool: BotPool | None = None,
) -> list[dict[str, Any]]:
    """Steps of growing session counts until one fails twice (or the list ends; with
    ``stop_on_failure`` off, every step runs); ``show`` gets each step and the first step
    that held (the baseline)."""
    out: list[dict[str, Any]] = []
    for i, n in enumerate(steps):
        for attempt in range(2):  # one retry: other work on the machine causes spikes
            r = await run_step(
                base,
                pid,
                learner,
                n,
                seconds,
                seed=100 * i + attempt,
                learning=learning,
                window_s=window_s,
                counter=counter,
                extra_pids=extra_pids,
                pool=pool,
            )
            r["attempt"] = attempt + 1
            # Let the ended sessions' learners and rows settle (and be counted).
            await asyncio.sleep(settle_s)
            if counter is not None:
                logged = await asyncio.to_thread(counter.logged_between, *r["probe_wall"])
                r["samples_logged_per_s"] = round(logged / r["window_s"], 1)
            show(r, next((x for x in out if x["ok"]), None))
            out.append(r)
            if r["ok"]:
                break
        if not r["ok"] and stop_on_failure:
            break
    return out


def last_held(steps: list[dict[str, Any]]) -> int:
    """The largest session count of a step that held (0 if none)."""
    return max((s["sessions"] for s in steps if s["ok"]), default=0)
