"""How many live sessions the service holds at 30 Hz, its loopback round trip, and its
logging throughput: ``python -m bench.service [--json] [--step-seconds S] [--max-sogp N]
[--max-roger N] [--no-postgres]``.

A real ``uvicorn backend.main:app`` is started on 127.0.0.1 (free port, SQLite in a temp
directory, wrapped in ``timeout`` so it stops by itself), then the headless bots
(:mod:`backend.bots`, public protocol only, in this process) ramp concurrent AIBO + UGS
sessions, separately for SOGP (in the server's threads) and ROGER (a worker process per
session). Each ramp step runs its bots for ``--step-seconds`` (default 6); near the end
of the step, twice 2 s apart, every session's live status (``GET /api/sessions/{id}``)
gives its **tick lateness** — how late each tick started against its own deadline on the
drift-free schedule, over the last 90 ticks (``LiveSession.lateness_ms``) — and the
**round trip** from a frame being published to the first action answering it arriving
(``LiveSession.rtt_ms``). A step passes when the pooled lateness p99 of all its sessions'
ticks is ≤ 5 ms (at most 1 % of them later), every session ticked at ≥ 28.5 Hz (tick
counters between the probes) and no bot saw an error; a failing step is tried once more
(other work on the shared machine causes spikes), and the ramp stops at a step that fails
twice or at the maximum count. The baseline is the first step
(one session), measured in the same run: lateness p99 is also shown as a ratio to it.

Logging throughput reuses :func:`bench.sample_writer.measure` (the ``sustained`` figure:
``add`` on one thread, flushes in a worker thread, as in the service) on a temp SQLite file
and on a throw-away PostgreSQL server (``tests/db_servers.py``; skipped when PostgreSQL is
not installed or with ``--no-postgres``).

With ``--json`` the last line is one object: ``{"max_sogp_sessions", "max_roger_sessions",
"rtt_p50_ms", "rtt_p99_ms", "sqlite_samples_per_s", "postgres_samples_per_s", "steps",
...}``. Bots share the machine with the server, so the figures are a lower bound.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from alembic import command
from alembic.config import Config

from backend.bots import BotConfig, BotResult, rest, run_bots
from bench.local_server import local_server
from bench.sample_writer import measure as measure_writer

REPO = Path(__file__).resolve().parents[1]
LATENESS_P99_MS = 5.0  # a step passes when every session's tick lateness p99 is within this
MIN_TICK_HZ = 28.5  # the rate between probes carries ±0.5 Hz of HTTP probe jitter
SERVER_LIFETIME_S = 600  # the server stops by itself even if this process is killed
SOGP_STEPS = (1, 4, 8, 12, 16, 20, 24, 28, 32)
ROGER_STEPS = (1, 2, 3, 4, 5, 6, 8)


def _migrate(url: str) -> None:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")


@contextmanager
def serve(tmp: Path, deflate: bool = True) -> Iterator[tuple[str, int]]:
    """A uvicorn server on a fresh SQLite database; yields its base URL and the pid of its
    ``timeout`` wrapper (whose descendants are the server and its learner processes)."""
    url = f"sqlite:///{tmp / 'service.db'}"
    _migrate(url)
    env = {
        "SECRET_KEY": "bench-service-secret-0123456789abcdef",
        "RGAME_ADMIN_USERNAME": "admin",
        "RGAME_ADMIN_PASSWORD": "bench-admin-password",
    }
    args = [] if deflate else ["--ws-per-message-deflate", "false"]
    with local_server(
        url, tmp / "server.log", env=env, lifetime_s=SERVER_LIFETIME_S, uvicorn_args=args
    ) as server:
        yield server.base, server.pid


async def _live_status(base: str, r: BotResult) -> dict[str, Any] | None:
    if r.session_id is None or r.token is None:
        return None
    try:
        out = await rest(f"{base}/api/sessions/{r.session_id}", token=r.token)
    except OSError:
        return None
    return out.get("live")


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            kids = Path(f"/proc/{p}/task/{p}/children").read_text().split()
        except OSError:
            continue
        out.extend(int(k) for k in kids)
        todo.extend(int(k) for k in kids)
    return out


def server_cpu_seconds(pid: int) -> float | None:
    """CPU seconds (user + system) used so far by ``pid``'s descendants: the server and its
    learner processes (Linux ``/proc``; None elsewhere)."""
    tick = os.sysconf("SC_CLK_TCK")
    total, seen = 0.0, False
    for p in _descendants(pid):
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
        seen = True
    return total if seen else None


def _pool(statuses: list[dict[str, Any]], key: str, stat: str) -> list[float]:
    return [s[key][stat] for s in statuses if s[key]["n"]]


async def _step(
    base: str, pid: int, learner: str, n: int, seconds: float, seed: int
) -> dict[str, Any]:
    """Run ``n`` bots for ``seconds``; read every session's live status near the end (its
    timing window then covers the steady part of the step, after all bots joined)."""
    cfg = BotConfig(url=base, controller="ugs", seconds=seconds, learner=learner, seed=seed)
    bots: list[BotResult] = []
    task = asyncio.create_task(run_bots(cfg, n, results=bots))
    # Two probes 2 s apart near the end: the tick rate from the tick counters, and the
    # timing window (last 3 s) after every bot has joined.
    await asyncio.sleep(seconds - 2.6)
    t1, cpu1 = time.monotonic(), server_cpu_seconds(pid)
    before = await asyncio.gather(*(_live_status(base, r) for r in bots))
    await asyncio.sleep(max(0.0, t1 + 2.0 - time.monotonic()))
    t2, cpu2 = time.monotonic(), server_cpu_seconds(pid)
    found = await asyncio.gather(*(_live_status(base, r) for r in bots))
    summary = await task
    statuses = [s for s in found if s]
    rates = [
        (b["ticks"] - a["ticks"]) / (t2 - t1)
        for a, b in zip(before, found, strict=True)
        if a is not None and b is not None
    ]
    late_p50 = _pool(statuses, "tick_lateness_ms", "p50")
    late_p99 = _pool(statuses, "tick_lateness_ms", "p99")
    rtt_p50 = _pool(statuses, "frame_rtt_ms", "p50")
    rtt_p99 = _pool(statuses, "frame_rtt_ms", "p99")
    ticks_between = sum(
        b["ticks"] - a["ticks"] for a, b in zip(before, found, strict=True) if a and b
    )
    cpu_ms_per_tick = (
        1000 * (cpu2 - cpu1) / ticks_between
        if cpu1 is not None and cpu2 is not None and ticks_between
        else None
    )
    ticks = sum(s["tick_lateness_ms"]["n"] for s in statuses)
    late = sum(s["tick_lateness_ms"]["over_budget"] for s in statuses)
    ok = (
        len(late_p99) == n == len(rates)
        and late <= 0.01 * ticks  # pooled p99 of every session's ticks within the budget
        and min(rates) >= MIN_TICK_HZ
        and summary.errors == 0
    )
    return {
        "learner": learner,
        "sessions": n,
        "ok": ok,
        "ticks_over_5ms_pct": round(100 * late / ticks, 2) if ticks else None,
        "lateness_p50_ms": float(np.median(late_p50)) if late_p50 else None,
        "lateness_p99_ms_worst": max(late_p99) if late_p99 else None,
        "lateness_p99_ms_median": float(np.median(late_p99)) if late_p99 else None,
        "rtt_p50_ms": float(np.median(rtt_p50)) if rtt_p50 else None,
        "rtt_p99_ms": max(rtt_p99) if rtt_p99 else None,
        "client_frame_to_ack_p50_ms": summary.lag_p50_ms,
        "client_frame_to_ack_p99_ms": summary.lag_p99_ms,
        "min_ticks_per_s": round(min(rates), 2) if rates else None,
        "overruns": sum(s["overruns"] for s in statuses),
        "server_cpu_ms_per_tick": None if cpu_ms_per_tick is None else round(cpu_ms_per_tick, 3),
        "inline_sessions": sum(bool(s.get("inline")) for s in statuses),
        "work_ms_median": (
            float(np.median([s["work_ms"] for s in statuses])) if statuses else None
        ),
        "errors": summary.errors,
    }


def _print_step(r: dict[str, Any], base_p99: float | None) -> None:
    ratio = (
        f"{r['lateness_p99_ms_worst'] / base_p99:5.1f}x"
        if base_p99 and r["lateness_p99_ms_worst"] is not None
        else "    -"
    )
    over = r["ticks_over_5ms_pct"]
    print(
        f"  {r['learner']:<5} {r['sessions']:>3} sessions  lateness p50 "
        f"{_ms(r['lateness_p50_ms'])} >5ms {over or 0:5.2f}%"
        f"  p99 worst {_ms(r['lateness_p99_ms_worst'])} ({ratio})"
        f"  rtt p50 {_ms(r['rtt_p50_ms'])} p99 {_ms(r['rtt_p99_ms'])}"
        f"  min {r['min_ticks_per_s'] or 0:5.1f} Hz  cpu/tick {_ms(r['server_cpu_ms_per_tick'])}"
        f" ms  overruns {r['overruns']}"
        f"  inline {r['inline_sessions']}  work {_ms(r['work_ms_median'])} ms"
        f"  errors {r['errors']}  {'ok' if r['ok'] else 'FAIL'}",
        flush=True,
    )


def _ms(x: float | None) -> str:
    return "   -  " if x is None else f"{x:6.2f}"


async def ramp(
    base: str, pid: int, learner: str, steps: tuple[int, ...], seconds: float
) -> list[dict[str, Any]]:
    """Steps of growing session counts until one fails (or the list ends)."""
    out: list[dict[str, Any]] = []
    for i, n in enumerate(steps):
        for attempt in range(2):  # one retry: other work on the machine causes spikes
            r = await _step(base, pid, learner, n, seconds, seed=100 * i + attempt)
            r["attempt"] = attempt + 1
            baseline = next((x["lateness_p99_ms_worst"] for x in out if x["ok"]), None)
            _print_step(r, baseline)
            out.append(r)
            if r["ok"]:
                break
        if not r["ok"]:
            break
        await asyncio.sleep(1.0)  # let the ended sessions' learners and rows settle
    return out


def _postgres_rate(rows: int) -> float | None:
    spec = importlib.util.spec_from_file_location("db_servers", REPO / "tests" / "db_servers.py")
    assert spec is not None and spec.loader is not None
    db_servers = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = db_servers  # its dataclasses look their module up
    spec.loader.exec_module(db_servers)
    if db_servers.postgres_bindir() is None and not os.environ.get("RGAME_TEST_POSTGRES_URL"):
        print("postgres: not installed (scripts/ensure_postgres.sh), skipped")
        return None
    with db_servers.running_postgres() as server:
        r = measure_writer(server.create_database("rgame_bench"), rows)
    _print_writer(r)
    return r["sustained_rows_per_s"]


def _print_writer(r: dict[str, Any]) -> None:
    print(
        f"  {r['backend']:<10} ({r['method']}) sustained {r['sustained_rows_per_s']:8.0f} "
        f"samples/s, one thread {r['batched_rows_per_s']:8.0f}, Core path "
        f"{r['core_batched_rows_per_s']:8.0f}, unbatched {r['unbatched_rows_per_s']:6.0f} "
        f"({r['batched_vs_unbatched']:.1f}x)",
        flush=True,
    )


def _last_ok(steps: list[dict[str, Any]]) -> int:
    ok = [s["sessions"] for s in steps if s["ok"]]
    return max(ok) if ok else 0


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.service", description=__doc__)
    ap.add_argument("--step-seconds", type=float, default=6.0, help="bots' run per step")
    ap.add_argument("--max-sogp", type=int, default=SOGP_STEPS[-1])
    ap.add_argument("--max-roger", type=int, default=ROGER_STEPS[-1])
    ap.add_argument("--rows", type=int, default=20_000, help="samples per writer measure")
    ap.add_argument("--no-postgres", action="store_true")
    ap.add_argument(
        "--no-deflate", action="store_true", help="serve without websocket permessage-deflate"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    if not 5.0 <= args.step_seconds <= 30.0:
        ap.error("--step-seconds must be within [5, 30]")
    sogp = tuple(n for n in SOGP_STEPS if n <= args.max_sogp)
    roger = tuple(n for n in ROGER_STEPS if n <= args.max_roger)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        print(f"sessions at 30 Hz, tick lateness p99 <= {LATENESS_P99_MS} ms (AIBO, UGS bots)")
        with serve(Path(tmp), deflate=not args.no_deflate) as (base, pid):
            s = args.step_seconds
            sogp_steps = asyncio.run(ramp(base, pid, "sogp", sogp, s)) if sogp else []
            roger_steps = asyncio.run(ramp(base, pid, "roger", roger, s)) if roger else []
        print("logging throughput (bench.sample_writer)")
        r = measure_writer(f"sqlite:///{Path(tmp) / 'writer.db'}", args.rows)
        _print_writer(r)
        sqlite_rate = r["sustained_rows_per_s"]
    pg_rate = None if args.no_postgres else _postgres_rate(args.rows)
    max_sogp, max_roger = _last_ok(sogp_steps), _last_ok(roger_steps)
    # Round trip at the largest SOGP load that held the schedule (else the first step).
    ok_steps = [s for s in sogp_steps if s["ok"]] or sogp_steps[:1]
    rtt = ok_steps[-1] if ok_steps else {"rtt_p50_ms": None, "rtt_p99_ms": None}
    result = {
        "max_sogp_sessions": max_sogp,
        "max_roger_sessions": max_roger,
        "rtt_p50_ms": rtt["rtt_p50_ms"],
        "rtt_p99_ms": rtt["rtt_p99_ms"],
        "rtt_at_sessions": rtt.get("sessions"),
        "sqlite_samples_per_s": round(sqlite_rate),
        "postgres_samples_per_s": None if pg_rate is None else round(pg_rate),
        "targets_met": {
            "sogp_16": max_sogp >= 16,
            "roger_4": max_roger >= 4,
            "sqlite_20k": sqlite_rate >= 20_000,
            "postgres_20k": pg_rate is not None and pg_rate >= 20_000,
        },
        "load_1min": round(os.getloadavg()[0], 2),
        "seconds": round(time.monotonic() - t0, 1),
        "steps": sogp_steps + roger_steps,
    }
    print(
        f"max sessions: SOGP {max_sogp}, ROGER {max_roger}; round trip p50 "
        f"{_ms(result['rtt_p50_ms'])} ms, p99 {_ms(result['rtt_p99_ms'])} ms; load "
        f"{result['load_1min']}; {result['seconds']} s"
    )
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
