"""How many live sessions the service holds at 30 Hz, its loopback round trip, and its
logging throughput: ``python -m bench.service [--json] [--step-seconds S] [--max-sogp N]
[--max-roger N] [--bot-processes K] [--deflate] [--no-postgres] [--shards N [--no-baseline]]``.

A real ``uvicorn backend.main:app`` is started on 127.0.0.1 (free port, SQLite in a temp
directory, wrapped in ``timeout`` so it stops by itself), then the headless bots
(:mod:`backend.bots`, public protocol only; in ``--bot-processes`` worker processes,
default 2, :class:`bench.bot_pool.BotPool`, so that the bench's own probing never pauses
them) ramp concurrent AIBO + UGS sessions, separately for SOGP (in the server's threads)
and ROGER (a worker process per session). Each ramp step runs its bots for
``--step-seconds`` (default 8; ROGER 3 s more: its sessions' worker processes start
first); near the end of the step, twice 3.3 s apart (each probe
spread over 1 s), every session's live status (``GET /api/sessions/{id}``) gives its **tick
lateness** — how late each tick started against its own deadline on the drift-free
schedule, over the last 90 ticks (``LiveSession.lateness_ms``) — and the **round trip** from
a frame being published to the first action answering it arriving (``LiveSession.rtt_ms``),
each with the count over 5 ms. A step passes when the pooled lateness p99 of all its
sessions' ticks is ≤ 5 ms (at most 1 % of them later), every session ticked at ≥ 28.5 Hz
(tick counters between the probes) and no bot saw an error; a failing step is tried once
more (other work on the shared machine causes spikes), and the ramp stops at a step that
fails twice or at the maximum count. The baseline is the first step (one session),
measured in the same run: lateness p99 is also shown as a ratio to it. Round trips are
reported three ways: ``rtt_p99_ms`` (the worst session's p99, over its last 90), the
median session's p99, and ``rtt_over_5ms_pct``, the pooled share of every session's round
trips over 5 ms (at most 1 %: a pooled p99 within 5 ms), at the first SOGP step of ≥ 50
sessions that held (the target load; ``rtt_at_sessions``), else the largest that held.

Logging throughput reuses :func:`bench.sample_writer.measure` (its ``sustained`` figure:
``add`` for interleaved sessions on one thread, flushes in a worker thread at the registry's
poll, as in the service; the same definition as ``bench.sample_writer``'s
``sqlite_samples_per_s`` / ``postgres_samples_per_s``) on a temp SQLite file (WAL,
``synchronous=NORMAL``, as ``backend/core/db.py`` opens it) and on a throw-away PostgreSQL
server with production durability (``fsync``, ``synchronous_commit``, ``full_page_writes``
on; ``tests/db_servers.py``; skipped when PostgreSQL is not installed or with
``--no-postgres``).

With ``--shards N`` the ramps run against the sharded layout (``python -m backend.cluster``:
N session processes, an API-only process, nginx; the bots and the probes go through the
proxy) and, first in the same run, against the single process (``baseline``; skip it with
``--no-baseline``); the top-level figures are then the sharded layout's. Server CPU and
memory are those of every process of the layout (nginx and the API process included).
``cost_per_session`` gives, at one session and at the largest step that held, the server's
CPU (% of a core) and resident memory (proportional set size, MB) per session.

With ``--json`` the last line is one object: ``{"max_sogp_sessions", "max_roger_sessions",
"rtt_p50_ms", "rtt_p99_ms", "sqlite_samples_per_s", "postgres_samples_per_s", "steps",
...}``. Bots share the machine with the server, so the figures are a lower bound.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.bot_pool import BotPool
from bench.sample_writer import TARGET as WRITER_TARGET
from bench.sample_writer import durable_postgres
from bench.sample_writer import measure as measure_writer
from bench.session_ramp import (
    LATENESS_P99_MS,
    postgres_available,
    ramp,
    serve,
    serve_sharded,
)
from bench.session_ramp import last_held as _last_ok

SOGP_STEPS = (1, 4, 8, 12, 16, 20, 24, 28, 32, 40, 48, 56, 64)
ROGER_STEPS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 20)
# The tops of the ramps: one process; the sharded layout.
MAX_SINGLE = {"sogp": 32, "roger": 8}
MAX_SHARDED = {"sogp": 64, "roger": 20}


ROGER_EXTRA_S = 3.0  # added to --step-seconds for the ROGER ramp (their set-up is slower)
SOGP_TARGET = 50  # sessions (issue 21): the round trip is reported at this load
RTT_KEYS = ("rtt_p50_ms", "rtt_p99_ms", "rtt_p99_ms_median", "rtt_over_5ms_pct")
"""The round-trip figures of a step (bench.session_ramp.run_step) the summary carries."""


def _print_step(r: dict[str, Any], baseline: dict[str, Any] | None) -> None:
    base_p99 = None if baseline is None else baseline["lateness_p99_ms_worst"]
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
        f" >5ms {r['rtt_over_5ms_pct'] or 0:5.2f}%"
        f"  min {r['min_ticks_per_s'] or 0:5.1f} Hz  cpu/tick {_ms(r['server_cpu_ms_per_tick'])}"
        f" ms  overruns {r['overruns']}"
        f"  inline {r['inline_sessions']}  work {_ms(r['work_ms_median'])} ms"
        f"  errors {r['errors']}  {'ok' if r['ok'] else 'FAIL'}",
        flush=True,
    )


def _ms(x: float | None) -> str:
    return "   -  " if x is None else f"{x:6.2f}"


def _postgres_rate(rows: int) -> float | None:
    if not postgres_available():
        print("postgres: not installed (scripts/ensure_postgres.sh), skipped")
        return None
    with durable_postgres() as (new_database, pid):
        r = measure_writer(new_database(), rows, server=pid)
    _print_writer(r)
    return r["sustained_rows_per_s"]


def _print_writer(r: dict[str, Any]) -> None:
    print(
        f"  {r['backend']:<10} ({r['method']}; {r['durability']}) sustained "
        f"{r['sustained_rows_per_s']:8.0f} samples/s, one thread {r['batched_rows_per_s']:8.0f}"
        f", Core path {r['core_batched_rows_per_s']:8.0f}, unbatched "
        f"{r['unbatched_rows_per_s']:6.0f} ({r['sustained_vs_unbatched']:.1f}x)",
        flush=True,
    )


def _layout(
    tmp: Path, shards: int, sogp: tuple[int, ...], roger: tuple[int, ...], seconds: float,
    deflate: bool, bot_processes: int,
) -> list[dict[str, Any]]:  # fmt: skip
    """The SOGP and ROGER ramps against one layout (``shards`` 0: the single process)."""
    name = "one process" if not shards else f"{shards} session shards + API process + nginx"
    print(f"layout: {name}", flush=True)
    if shards:
        server_cm = serve_sharded(tmp, shards, deflate=deflate)
    else:
        server_cm = serve(tmp, deflate=deflate)
    pool = BotPool(bot_processes) if bot_processes else None
    try:
        with server_cm as server:
            base, pid = server.base, server.pid
            steps = []
            # A ROGER session starts a worker process: at 16 of them on two cores the last
            # bots join ~4 s in, after the 8-s step's first probe; their steps run longer.
            for learner, counts, secs in (
                ("sogp", sogp, seconds),
                ("roger", roger, seconds + ROGER_EXTRA_S),
            ):
                if counts:
                    steps += asyncio.run(
                        ramp(base, pid, learner, counts, secs, show=_print_step, pool=pool)
                    )
    finally:
        if pool is not None:
            pool.close()
    for st in steps:
        st["shards"] = shards
    return steps


def _summary(steps: list[dict[str, Any]]) -> dict[str, Any]:
    sogp = [s for s in steps if s["learner"] == "sogp"]
    roger = [s for s in steps if s["learner"] == "roger"]
    max_sogp, max_roger = _last_ok(sogp), _last_ok(roger)
    # Round trip at the target load: the first SOGP step of at least SOGP_TARGET sessions
    # that held the schedule, else the largest that held (else the first step).
    ok_steps = [s for s in sogp if s["ok"]] or sogp[:1]
    at_target = [s for s in ok_steps if s["sessions"] >= SOGP_TARGET]
    rtt = at_target[0] if at_target else ok_steps[-1] if ok_steps else {}
    return {
        "max_sogp_sessions": max_sogp,
        "max_roger_sessions": max_roger,
        **{k: rtt.get(k) for k in RTT_KEYS},
        "rtt_at_sessions": rtt.get("sessions"),
        "cost_per_session": {
            "sogp": _cost(sogp),
            "roger": _cost(roger),
        },
    }


def _cost(steps: list[dict[str, Any]]) -> dict[str, Any] | None:
    """CPU (% of a core) and memory (MB) per session at one session and at the largest
    step that held; ``marginal_mb``: memory added per session between the two."""
    held = [s for s in steps if s["ok"]]
    if not held:
        return None

    def at(s: dict[str, Any]) -> dict[str, Any]:
        mem = s["server_pss_mb"] if s["server_pss_mb"] is not None else s["server_rss_mb"]
        return {
            "sessions": s["sessions"],
            "cpu_core_pct": s["cpu_core_pct_per_session"],
            "mb": round(mem / s["sessions"], 1),
            "server_mb": mem,
            "server_processes": s["server_processes"],
        }

    first, top = at(held[0]), at(held[-1])
    out = {"first": first, "largest": top}
    if top["sessions"] > first["sessions"]:
        out["marginal_mb"] = round(
            (top["server_mb"] - first["server_mb"]) / (top["sessions"] - first["sessions"]), 1
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.service", description=__doc__)
    ap.add_argument("--step-seconds", type=float, default=8.0, help="bots' run per step")
    ap.add_argument("--max-sogp", type=int, default=None, help="top of the SOGP ramp")
    ap.add_argument("--max-roger", type=int, default=None, help="top of the ROGER ramp")
    ap.add_argument("--rows", type=int, default=120_000, help="samples per writer measure")
    ap.add_argument("--no-postgres", action="store_true")
    ap.add_argument(
        "--deflate", action="store_true",
        help="offer websocket permessage-deflate (off in the product: ws_deflate)",
    )  # fmt: skip
    ap.add_argument("--shards", type=int, default=0, help="run the sharded layout (N shards)")
    ap.add_argument(
        "--no-baseline", action="store_true", help="with --shards: skip the single process"
    )
    ap.add_argument(
        "--bot-processes", type=int, default=2,
        help="worker processes for the bots (0: in this process, beside the probes)",
    )  # fmt: skip
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    if not 0 <= args.bot_processes <= 16:
        ap.error("--bot-processes must be within [0, 16]")
    if not 7.0 <= args.step_seconds <= 30.0:
        ap.error("--step-seconds must be within [7, 30]")
    if not 0 <= args.shards <= 16:
        ap.error("--shards must be within [0, 16]")
    tops = MAX_SHARDED if args.shards else MAX_SINGLE
    max_sogp = tops["sogp"] if args.max_sogp is None else args.max_sogp
    max_roger = tops["roger"] if args.max_roger is None else args.max_roger
    sogp = tuple(n for n in SOGP_STEPS if n <= max_sogp)
    roger = tuple(n for n in ROGER_STEPS if n <= max_roger)
    deflate = args.deflate
    t0 = time.monotonic()
    baseline: dict[str, Any] | None = None
    base_steps: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        print(f"sessions at 30 Hz, tick lateness p99 <= {LATENESS_P99_MS} ms (AIBO, UGS bots)")
        if args.shards and not args.no_baseline:
            single = (
                tuple(n for n in sogp if n <= MAX_SINGLE["sogp"]),
                tuple(n for n in roger if n <= MAX_SINGLE["roger"]),
            )
            base_steps = _layout(
                Path(tmp), 0, *single, args.step_seconds, deflate, args.bot_processes
            )
            baseline = _summary(base_steps)
        steps = _layout(
            Path(tmp), args.shards, sogp, roger, args.step_seconds, deflate, args.bot_processes
        )
        print("logging throughput (bench.sample_writer)")
        r = measure_writer(f"sqlite:///{Path(tmp) / 'writer.db'}", args.rows)
        _print_writer(r)
        sqlite_rate = r["sustained_rows_per_s"]
    pg_rate = None if args.no_postgres else _postgres_rate(args.rows)
    summary = _summary(steps)
    result = {
        **{k: summary[k] for k in ("max_sogp_sessions", "max_roger_sessions")},
        **{k: summary[k] for k in (*RTT_KEYS, "rtt_at_sessions")},
        "sqlite_samples_per_s": round(sqlite_rate),
        "postgres_samples_per_s": None if pg_rate is None else round(pg_rate),
        "shards": args.shards,
        "cost_per_session": summary["cost_per_session"],
        "baseline": baseline,
        "targets_met": {
            "sogp_50": summary["max_sogp_sessions"] >= 50,
            "roger_16": summary["max_roger_sessions"] >= 16,
            "rtt_p99_5ms": summary["rtt_p99_ms"] is not None and summary["rtt_p99_ms"] <= 5.0,
            # the pooled p99 (every round trip of every session) within 5 ms
            "rtt_pooled_p99_5ms": summary["rtt_over_5ms_pct"] is not None
            and summary["rtt_over_5ms_pct"] <= 1.0,
            "sqlite_100k": sqlite_rate >= WRITER_TARGET,
            "postgres_100k": pg_rate is not None and pg_rate >= WRITER_TARGET,
        },
        "load_1min": round(os.getloadavg()[0], 2),
        "seconds": round(time.monotonic() - t0, 1),
        "steps": base_steps + steps,
    }
    if baseline is not None:
        print(
            f"single process: SOGP {baseline['max_sogp_sessions']}, ROGER "
            f"{baseline['max_roger_sessions']}; round trip p99 {_ms(baseline['rtt_p99_ms'])} ms, "
            f"{baseline['rtt_over_5ms_pct']}% over 5 ms"
        )
    print(
        f"max sessions{f' ({args.shards} shards)' if args.shards else ''}: SOGP "
        f"{result['max_sogp_sessions']}, ROGER {result['max_roger_sessions']}; round trip p50 "
        f"{_ms(result['rtt_p50_ms'])} ms, p99 {_ms(result['rtt_p99_ms'])} ms, "
        f"{result['rtt_over_5ms_pct']}% over 5 ms; load "
        f"{result['load_1min']}; {result['seconds']} s"
    )
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
