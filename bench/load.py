"""Load: how many live sessions of each kind the service holds at 30 Hz, on SQLite and on
PostgreSQL, and what each costs: ``python -m bench.load [--json] [--quick]
[--step-seconds S] [--no-postgres]``.

For each database (a fresh SQLite file; a throw-away loopback PostgreSQL server from
``tests/db_servers.py``, skipped if not installed or with ``--no-postgres``) a real
``uvicorn backend.main:app`` runs in a subprocess (:func:`bench.session_ramp.serve`), and
headless bots (:mod:`backend.bots`: guests, REST + websocket, the UGS hand-coded controller
answering every frame) ramp concurrent AIBO sessions of three kinds:

* ``hcc`` — the bots' HCC demonstrates and nothing learns (``learning: false``; the SOGP
  learner predicts from nothing each tick): the service's own cost per session;
* ``sogp`` — SOGP learning from the bots (in the server's threads);
* ``roger`` — ROGER learning from the bots (a worker process per session).

Each step runs its bots for ``--step-seconds`` and probes twice, ``window`` apart near the
end (:func:`bench.session_ramp.run_step`); it *holds* when the pooled tick lateness p99 of
all sessions' last 90 ticks is ≤ 5 ms, every session ticked at ≥ 28.5 Hz and no bot saw
an error. A failing step is tried once more; the ramp of a kind stops at a step that fails
twice or at the end of its list (``limit_found`` false: the capacity is at least that).

Per (kind, database) the report gives sessions held and, at the 1-session baseline step
and at the largest step that held: server CPU per session (% of one core: the server and
its learner processes, between the probes), memory per session (RSS and PSS of the server
process tree, learner processes included, minus the idle server's, divided by the
sessions), logging throughput (``samples`` rows committed per second between the probes,
and rows whose tick fell between the probes counted after the flush, against the ticks
the sessions ran), and the round trip frame → action: the bots' frame received → ack
received, p50 / p99. Ratios are against the 1-session step of the same ramp. With ``--json``
the last line is one object ``{"results": [...], "steps": [...], "load_1min", ...}``.

``--quick`` (development, ≈ 2 min): 6 s steps of 1 and 8 (ROGER 1 and 2) sessions, both
run even if the first fails (then "held" is the largest step that held).
The full run (≈ 15–30 min) ramps each kind to failure. Bots share the machine with the
server, so the capacities are lower bounds.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from backend.bots import BotConfig, run_bots
from backend.local_server import LocalServer
from bench.process_tree import TreeMemory, tree_cpu_seconds, tree_memory
from bench.session_ramp import (
    LATENESS_P99_MS,
    SampleCounter,
    last_held,
    postgres_available,
    postgres_pids,
    ramp,
    serve,
    throwaway_postgres,
)

Database = tuple[str, str, Callable[[], list[int]]]  # name, URL, its server's processes
# kind -> (learner, learning)
KINDS: dict[str, tuple[str, bool]] = {
    "hcc": ("sogp", False),
    "sogp": ("sogp", True),
    "roger": ("roger", True),
}
FULL_STEPS: dict[str, tuple[int, ...]] = {
    "hcc": (1, 4, 8, 12, 16, 20, 24, 28, 32, 40, 48, 56, 64),
    "sogp": (1, 4, 8, 12, 16, 20, 24, 28, 32, 40, 48),
    "roger": (1, 2, 3, 4, 5, 6, 8, 10, 12),
}
QUICK_STEPS: dict[str, tuple[int, ...]] = {"hcc": (1, 8), "sogp": (1, 8), "roger": (1, 2)}
IDLE_S = 2.0  # the idle server's CPU and memory are measured over this before a ramp
WARMUP_S = 4.0  # one session of each learner first: imports and caches are not per session


def _print_step(r: dict[str, Any], baseline: dict[str, Any] | None) -> None:
    cpu = r["cpu_core_pct_per_session"]
    ratio = (
        f"{cpu / baseline['cpu_core_pct_per_session']:4.2f}x"
        if baseline and cpu is not None and baseline["cpu_core_pct_per_session"]
        else "  -  "
    )
    print(
        f"    {r['kind']:<5} {r['sessions']:>3} sessions  lateness p99 "
        f"{_f(r['lateness_p99_ms_worst'])} ms (>5 ms {r['ticks_over_5ms_pct'] or 0:5.2f}%)"
        f"  min {r['min_ticks_per_s'] or 0:5.1f} Hz  cpu/session {_f(cpu)}% ({ratio})"
        f"  tree RSS {r['server_rss_mb']:6.0f} MB ({r['server_processes']} proc)"
        f"  logged {r.get('samples_logged_per_s', 0):6.0f}/s of {r['ticks_per_s']:6.0f}"
        f"  ack p50 {_f(r['client_frame_to_ack_p50_ms'])} p99 "
        f"{_f(r['client_frame_to_ack_p99_ms'])} ms  errors {r['errors']}"
        f"  {'ok' if r['ok'] else 'FAIL'}",
        flush=True,
    )


def _f(x: float | None) -> str:
    return "  -  " if x is None else f"{x:6.2f}"


def _idle(pid: int) -> tuple[float | None, TreeMemory]:
    c1, t1 = tree_cpu_seconds(pid), time.monotonic()
    time.sleep(IDLE_S)
    c2, t2 = tree_cpu_seconds(pid), time.monotonic()
    cores = None if c1 is None or c2 is None else (c2 - c1) / (t2 - t1)
    return cores, tree_memory(pid)


def _per_session_mb(step: dict[str, Any], idle: TreeMemory, key: str) -> float | None:
    total = step.get(f"server_{key}_mb")
    base = idle.rss_mb if key == "rss" else idle.pss_mb
    if total is None or base is None:
        return None
    return round((total - base) / step["sessions"], 2)


def _figures(step: dict[str, Any], idle: TreeMemory) -> dict[str, Any]:
    expected = step["ticks_per_s"]
    logged = step.get("samples_logged_per_s")
    return {
        "sessions": step["sessions"],
        "lateness_p99_ms": step["lateness_p99_ms_worst"],
        "cpu_core_pct_per_session": step["cpu_core_pct_per_session"],
        "server_cpu_cores": step["server_cpu_cores"],
        "db_cpu_cores": step["db_cpu_cores"],
        "rss_mb_per_session": _per_session_mb(step, idle, "rss"),
        "pss_mb_per_session": _per_session_mb(step, idle, "pss"),
        "server_rss_mb": step["server_rss_mb"],
        "server_pss_mb": step["server_pss_mb"],
        "samples_logged_per_s": logged,
        "samples_committed_per_s": step.get("samples_committed_per_s"),
        "ticks_per_s": expected,
        "logged_vs_ticks": round(logged / expected, 3) if logged and expected else None,
        "frame_to_ack_p50_ms": step["client_frame_to_ack_p50_ms"],
        "frame_to_ack_p99_ms": step["client_frame_to_ack_p99_ms"],
        "server_rtt_p50_ms": step["rtt_p50_ms"],
        "server_rtt_p99_ms": step["rtt_p99_ms"],
        "learner_updates": step["learner_updates"],
    }


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


def _summary(
    kind: str, database: str, steps: list[dict[str, Any]], idle: TreeMemory, idle_cores: float
) -> dict[str, Any]:
    held = [s for s in steps if s["ok"]]
    base = next((s for s in steps if s["sessions"] == 1 and s["ok"]), steps[0])
    top = held[-1] if held else base
    b, t = _figures(base, idle), _figures(top, idle)
    return {
        "kind": kind,
        "database": database,
        "sessions_held": last_held(steps),
        "limit_found": not steps[-1]["ok"],
        "idle_rss_mb": round(idle.rss_mb, 1),
        "idle_pss_mb": None if idle.pss_mb is None else round(idle.pss_mb, 1),
        "idle_cpu_cores": None if idle_cores is None else round(idle_cores, 3),
        "baseline": b,
        "at_held": t,
        "ratios_at_held_vs_baseline": {
            "cpu_per_session": _ratio(t["cpu_core_pct_per_session"], b["cpu_core_pct_per_session"]),
            "pss_per_session": _ratio(t["pss_mb_per_session"], b["pss_mb_per_session"]),
            "rss_per_session": _ratio(t["rss_mb_per_session"], b["rss_mb_per_session"]),
            "frame_to_ack_p99": _ratio(t["frame_to_ack_p99_ms"], b["frame_to_ack_p99_ms"]),
            "lateness_p99": _ratio(t["lateness_p99_ms"], b["lateness_p99_ms"]),
        },
    }


def _print_summary(rows: list[dict[str, Any]]) -> None:
    print(
        "\nkind  database    held  cpu %core/session  PSS MB/session  RSS MB/session"
        "  samples logged/s (of ticks/s)  frame->ack p50 / p99 ms"
    )
    for r in rows:
        b, t, q = r["baseline"], r["at_held"], r["ratios_at_held_vs_baseline"]
        held = f"{r['sessions_held']}{'' if r['limit_found'] else '+'}"
        print(
            f"{r['kind']:<5} {r['database']:<10} {held:>5}"
            f"  {_f(b['cpu_core_pct_per_session'])} -> {_f(t['cpu_core_pct_per_session'])}"
            f" ({_x(q['cpu_per_session'])})"
            f"  {_f(b['pss_mb_per_session'])} -> {_f(t['pss_mb_per_session'])}"
            f"  {_f(b['rss_mb_per_session'])} -> {_f(t['rss_mb_per_session'])}"
            f"  {t['samples_logged_per_s'] or 0:7.0f} ({t['ticks_per_s']:5.0f})"
            f"  {_f(b['frame_to_ack_p50_ms'])} / {_f(b['frame_to_ack_p99_ms'])} -> "
            f"{_f(t['frame_to_ack_p50_ms'])} / {_f(t['frame_to_ack_p99_ms'])}",
            flush=True,
        )
    print(
        "(baseline = the 1-session step -> the largest step that held; '+' = the ramp "
        "ended without a failing step)"
    )


def _x(r: float | None) -> str:
    return "  -  " if r is None else f"{r:.2f}x"


@contextlib.contextmanager
def _databases(tmp: Path, postgres: bool) -> Iterator[list[Database]]:
    """(name, URL, database processes) for SQLite and, when available, PostgreSQL."""
    out: list[Database] = [("sqlite", f"sqlite:///{tmp / 'load.db'}", list)]
    if not postgres:
        yield out
        return
    if not postgres_available():
        print("postgresql: not installed (scripts/ensure_postgres.sh), skipped", flush=True)
        yield out
        return
    with throwaway_postgres() as pg:
        out.append(("postgresql", pg.create_database("rgame_load"), lambda: postgres_pids(pg)))
        yield out


def _run_database(
    server: LocalServer,
    database: str,
    url: str,
    db_pids: Callable[[], list[int]],
    steps_for: dict[str, tuple[int, ...]],
    seconds: float,
    window: float,
    stop_on_failure: bool,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    counter = SampleCounter(url)
    summaries, all_steps = [], []
    try:
        # A fresh server imports and allocates on its first sessions (learner modules,
        # the ROGER worker's spawn), which is no session's own memory.
        for learner in sorted({k[0] for k in KINDS.values()}):
            asyncio.run(run_bots(BotConfig(url=server.base, seconds=WARMUP_S, learner=learner), 1))
        for kind, (learner, learning) in KINDS.items():
            idle_cores, idle = _idle(server.pid)
            print(
                f"  {database} / {kind} ({learner}{'' if learning else ', learning off'}): "
                f"idle server {idle.rss_mb:.0f} MB RSS, "
                f"{'-' if idle.pss_mb is None else f'{idle.pss_mb:.0f}'} MB PSS",
                flush=True,
            )

            def show(r: dict[str, Any], baseline: dict[str, Any] | None, kind: str = kind) -> None:
                r["kind"], r["database"] = kind, database
                _print_step(r, baseline)

            steps = asyncio.run(
                ramp(
                    server.base,
                    server.pid,
                    learner,
                    steps_for[kind],
                    seconds,
                    show=show,
                    learning=learning,
                    window_s=window,
                    counter=counter,
                    extra_pids=db_pids,
                    stop_on_failure=stop_on_failure,
                )
            )
            all_steps.extend(steps)
            summaries.append(_summary(kind, database, steps, idle, idle_cores))
    finally:
        counter.close()
    return summaries, all_steps


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="short steps of 1 and 8 (2) sessions")
    ap.add_argument("--step-seconds", type=float, default=None, help="bots' run per step")
    ap.add_argument("--no-postgres", action="store_true")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    seconds = args.step_seconds or (6.0 if args.quick else 12.0)
    if not 6.0 <= seconds <= 60.0:
        ap.error("--step-seconds must be within [6, 60]")
    # probes (each spread over 1 s) after ≥ 2.4 s of joining, ending 0.6 s before the end
    window = min(seconds - 4.0, 6.0)
    steps_for = QUICK_STEPS if args.quick else FULL_STEPS
    t0, load0 = time.monotonic(), os.getloadavg()
    print(
        f"sessions at 30 Hz until tick lateness p99 > {LATENESS_P99_MS} ms (AIBO, UGS bots); "
        f"{seconds:g} s steps, {window:g} s window; load {load0[0]:.2f} {load0[1]:.2f}",
        flush=True,
    )
    summaries: list[dict[str, Any]] = []
    steps: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="rgame-load-") as tmp_name:
        tmp = Path(tmp_name)
        with _databases(tmp, not args.no_postgres) as databases:
            for database, url, db_pids in databases:
                with serve(tmp, url) as server:
                    s, st = _run_database(
                        server, database, url, db_pids, steps_for, seconds, window, not args.quick
                    )
                summaries += s
                steps += st
    _print_summary(summaries)
    load1 = os.getloadavg()
    result = {
        "quick": args.quick,
        "step_seconds": seconds,
        "window_seconds": window,
        "lateness_budget_ms": LATENESS_P99_MS,
        "held": {f"{r['kind']}_{r['database']}": r["sessions_held"] for r in summaries},
        "results": summaries,
        "load_1min_start": round(load0[0], 2),
        "load_1min_end": round(load1[0], 2),
        "load_5min_end": round(load1[1], 2),
        "seconds": round(time.monotonic() - t0, 1),
        "steps": steps,
    }
    print(
        f"load average {load0[0]:.2f} at the start, {load1[0]:.2f} ({load1[1]:.2f} over 5 min) "
        f"at the end; {result['seconds']} s"
    )
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
