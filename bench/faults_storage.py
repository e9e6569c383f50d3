"""Storage faults against a real server: ``python -m bench.faults_storage [--quick]
[--cases baseline,pg_restart,pg_down_long,pg_readonly,sigkill] [--sessions 4] [--kills 5]
[--json]``.

A real server (``backend/local_server.py``, uvicorn in a subprocess) on a throw-away
PostgreSQL server (``tests/db_servers.py``), driven by bots (``backend.bots``, virtual
platform, ``sine`` demonstrator, SOGP) that record the newest frame they received and every
ack. After each case the database is read back:

- ``ticks_seen``: per session the newest frame id a client received (the server logged ticks
  0 .. frame-1 before sending it), summed; ``ticks_found``: those ticks found in
  ``samples``; ``ticks_lost`` = seen - found; ``gaps``: sessions whose stored ticks are not
  a gap-free prefix 0..n-1.
- ``actions_acked``: actions acknowledged to the bots at a tick the bot then saw logged
  (ack ``tick`` < the newest frame; the rest, ``actions_in_flight``, were taken in just
  before the bots stopped or the server died); ``actions_found``: those whose ``seq`` is in
  the ``action_seqs`` of a stored tick (every action taken in is listed there, applied or
  superseded: ``backend/sessions/live.py``); ``actions_duplicated``: listed more than once.

Cases:

``baseline``
    No fault: the ratios of the other cases are against it.
``pg_restart``
    PostgreSQL stopped (``pg_ctl stop -m fast``) for ``--down`` seconds mid-session and
    started again; the write buffer's bound (30 s by default) is not reached, so sessions
    should tick on (``ticks_during_outage`` against the 30 Hz expectation) and lose nothing.
``pg_down_long``
    PostgreSQL down longer than a bound of ``--bound-seconds`` (``RGAME_WRITE_MAX_BACKLOG_
    SECONDS``): sessions hold (``/api/health`` polled: ``degraded``, ``sessions_held``,
    ``pending`` rows ≤ the bound's rows), clients get ``storage_unavailable``, then resume
    after the restart and nothing is lost.
``pg_readonly``
    As ``pg_down_long`` but PostgreSQL stays up and refuses writes
    (``default_transaction_read_only``, SQLSTATE 25006; reads and REST keep working), then
    takes them again: the server must not stay stuck on the read-only connections it opened
    meanwhile.
``sigkill``
    The server process killed with SIGKILL ``--kills`` times at random moments mid-session
    (write settings ``--batch-size`` 256 rows, ``--interval`` 1 s: the server's defaults):
    what is lost per kill against
    the bound that follows from the settings (ticks produced within one flush interval plus
    one flush poll, capped by about two batches).

The last line with ``--json`` is one object with a key per case.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import tempfile
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, select, text
from sqlalchemy.engine import make_url

from backend.bots import BotConfig, BotResult, run_bots
from backend.core.db import make_engine
from backend.local_server import LocalServer, local_server
from backend.storage.models import PlaySession, SampleRecord
from bench.session_ramp import db_servers as load_db_servers

REPO = Path(__file__).resolve().parents[1]
SECRET = "bench-faults-storage-secret-0123456789"
TICK_HZ = 30
FLUSH_POLL_S = 0.1  # SessionRegistry's default flush_poll
CASES = ("baseline", "pg_restart", "pg_down_long", "pg_readonly", "sigkill")


def migrate(url: str) -> str:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")
    return url


def set_read_only(admin_url: str, url: str, on: bool) -> None:
    """Make the PostgreSQL database at ``url`` read-only for new connections
    (``default_transaction_read_only``; writes then fail with SQLSTATE 25006) and drop its
    current connections so the server's next ones see it, or writable again (``on`` False;
    connections opened meanwhile stay read-only: the server must discard them)."""
    name = make_url(url).database
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as c:
            if on:
                c.execute(text(f'ALTER DATABASE "{name}" SET default_transaction_read_only = on'))
                c.execute(
                    text(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                        "WHERE datname = :d AND pid <> pg_backend_pid()"
                    ),
                    {"d": name},
                )
            else:
                c.execute(text(f'ALTER DATABASE "{name}" RESET default_transaction_read_only'))
    finally:
        admin.dispose()


def server_process(server: LocalServer) -> int:
    """The uvicorn process's pid (``LocalServer.pid`` is its ``timeout`` wrapper)."""
    children = Path(f"/proc/{server.pid}/task/{server.pid}/children").read_text().split()
    if not children:
        raise RuntimeError("the server process has already exited")
    return int(children[0])


def health(base: str) -> dict[str, Any]:
    with urllib.request.urlopen(f"{base}/api/health", timeout=5) as r:
        return json.loads(r.read())


def lateness_p99_ms(base: str, results: list[BotResult]) -> float | None:
    """The worst of the sessions' tick-lateness p99 over their last 90 ticks (3 s), from
    ``GET /api/sessions/{id}`` (``live.tick_lateness_ms``)."""
    worst = None
    for r in results:
        if r.session_id is None or r.token is None:
            continue
        req = urllib.request.Request(f"{base}/api/sessions/{r.session_id}")
        req.add_header("Authorization", f"Bearer {r.token}")
        try:
            with urllib.request.urlopen(req, timeout=5) as resp:
                live = json.loads(resp.read()).get("live") or {}
        except OSError:
            continue  # the database is down: the REST side answers 503
        p99 = (live.get("tick_lateness_ms") or {}).get("p99")
        if p99 is not None:
            worst = p99 if worst is None else max(worst, p99)
    return worst


def count_found(database_url: str, results: list[BotResult]) -> dict[str, Any]:
    """Acknowledged (what the bots saw) against what the database holds; see the module
    docstring for the fields. ``per_session`` lists ``[seen, found]`` per session."""
    engine = make_engine(database_url)
    out: dict[str, Any] = {
        "sessions": 0,
        "ticks_seen": 0,
        "ticks_found": 0,
        "ticks_lost": 0,
        "gaps": 0,
        "actions_acked": 0,
        "actions_found": 0,
        "actions_duplicated": 0,
        "actions_in_flight": 0,
        "per_session": [],
    }
    try:
        with engine.connect() as db:
            for r in results:
                if r.session_id is None:
                    continue
                db_id = db.scalar(
                    select(PlaySession.id).where(PlaySession.public_id == r.session_id)
                )
                rows = db.execute(
                    select(SampleRecord.tick, SampleRecord.frame_answered, SampleRecord.info)
                    .where(SampleRecord.session_id == db_id)
                    .order_by(SampleRecord.tick)
                ).all()
                ticks = [t for t, _, _ in rows]
                seen = max(r.last_frame, 0)
                found = sum(t < seen for t in ticks)
                # Each acked action's seq is logged in the action_seqs of the tick whose
                # arbitration first saw it: the tick the ack names, logged before frame
                # tick + 1 went out. Acks of ticks no client saw logged are in flight.
                logged: dict[int, int] = {}
                for _, _, info in rows:
                    for q in (info or {}).get("action_seqs", ()):
                        logged[q] = logged.get(q, 0) + 1
                acked = {q for q, tick, _ in r.acks if tick < seen}
                out["actions_in_flight"] += len({q for q, _, _ in r.acks}) - len(acked)
                out["sessions"] += 1
                out["ticks_seen"] += seen
                out["ticks_found"] += found
                out["ticks_lost"] += seen - found
                out["gaps"] += int(ticks != list(range(len(ticks))))
                out["actions_acked"] += len(acked)
                out["actions_found"] += sum(q in logged for q in acked)
                out["actions_duplicated"] += sum(logged.get(q, 0) > 1 for q in acked)
                out["per_session"].append([seen, found])
    finally:
        engine.dispose()
    return out


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    return {
        "SECRET_KEY": SECRET,
        "RGAME_LEARNER_KIND": "sogp",
        "RGAME_LEARNER_PROCESS_KINDS": "[]",
        **(extra or {}),
    }


def _bots(base: str, seconds: float, *, end: bool = True, seed: int = 0) -> BotConfig:
    return BotConfig(
        url=base,
        controller="sine",
        seconds=seconds,
        learner="sogp",
        seed=seed,
        end_sessions=end,
        record_acks=True,
    )


async def _drive(
    cfg: BotConfig, sessions: int, fault: Callable[[list[BotResult]], Any]
) -> list[BotResult]:
    """Run the bots and, alongside, the coroutine ``fault(results)``."""
    results: list[BotResult] = []
    bots = asyncio.create_task(run_bots(cfg, sessions, results=results))
    await asyncio.sleep(0)  # run_bots fills ``results`` at once
    try:
        await fault(results)
    finally:
        await bots
    return results


async def _until_all_joined(results: list[BotResult], timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while not results or any(r.last_frame < 0 for r in results):
        if time.monotonic() > end:
            raise RuntimeError("the bots did not join their sessions")
        await asyncio.sleep(0.05)


def _errors(results: list[BotResult]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in results:
        for k, v in r.errors.items():
            out[k] = out.get(k, 0) + v
    return out


def _frames(results: list[BotResult]) -> int:
    return sum(max(r.last_frame, 0) for r in results)


@contextlib.contextmanager
def _server(
    url: str, workdir: Path, name: str, env: dict[str, str] | None = None, lifetime: float = 300
) -> Iterator[LocalServer]:
    with local_server(url, workdir / f"{name}.log", env=_env(env), lifetime_s=lifetime) as srv:
        yield srv


def case_baseline(pg: Any, workdir: Path, sessions: int, seconds: float) -> dict[str, Any]:
    url = migrate(pg.create_database("rgame_faults"))
    lateness: dict[str, Any] = {}
    with _server(url, workdir, "baseline") as srv:

        async def nothing(results: list[BotResult]) -> None:
            await _until_all_joined(results)
            await asyncio.sleep(seconds / 2)
            lateness["tick_lateness_p99_ms"] = await asyncio.to_thread(
                lateness_p99_ms, srv.base, results
            )

        results = asyncio.run(_drive(_bots(srv.base, seconds), sessions, nothing))
    return {
        **count_found(url, results),
        **lateness,
        "errors": _errors(results),
        "seconds": seconds,
    }


def case_pg_restart(
    pg: Any, workdir: Path, sessions: int, seconds: float, down: float
) -> dict[str, Any]:
    url = migrate(pg.create_database("rgame_faults"))
    timeline: dict[str, Any] = {}
    with _server(url, workdir, "pg_restart") as srv:

        async def restart(results: list[BotResult]) -> None:
            await _until_all_joined(results)
            await asyncio.sleep(max(1.0, (seconds - down) / 3))
            before = _frames(results)
            t0 = time.monotonic()
            await asyncio.to_thread(pg.halt, "fast")
            await asyncio.sleep(down)
            during = _frames(results) - before
            timeline["degraded_during_outage"] = health(srv.base)["status"] == "degraded"
            await asyncio.to_thread(pg.restart)
            # the sessions' last 90 ticks: the end of the outage (REST needs the database)
            timeline["tick_lateness_p99_ms_outage"] = await asyncio.to_thread(
                lateness_p99_ms, srv.base, results
            )
            timeline["outage_s"] = round(time.monotonic() - t0, 2)
            timeline["ticks_during_outage"] = during
            timeline["ticks_expected_during_outage"] = round(down * TICK_HZ * sessions)
            end = time.monotonic() + 30
            while health(srv.base)["status"] != "ok" and time.monotonic() < end:
                await asyncio.sleep(0.1)
            timeline["recovered_s_after_restart"] = round(
                time.monotonic() - t0 - timeline["outage_s"], 2
            )

        results = asyncio.run(_drive(_bots(srv.base, seconds), sessions, restart))
    return {**count_found(url, results), **timeline, "errors": _errors(results), "down_s": down}


def case_pg_down_long(
    pg: Any,
    workdir: Path,
    sessions: int,
    seconds: float,
    down: float,
    bound_s: float,
    read_only: bool = False,
) -> dict[str, Any]:
    """PostgreSQL stopped (or, ``read_only``, refusing writes while up) for ``down``
    seconds, beyond a write bound of ``bound_s``."""
    url = migrate(pg.create_database("rgame_faults"))
    timeline: dict[str, Any] = {}
    env = {"RGAME_WRITE_MAX_BACKLOG_SECONDS": str(bound_s)}

    def fault_on() -> None:
        set_read_only(pg.url, url, True) if read_only else pg.halt("fast")

    def fault_off() -> None:
        set_read_only(pg.url, url, False) if read_only else pg.restart()

    name = "pg_readonly" if read_only else "pg_down_long"
    with _server(url, workdir, name, env) as srv:

        async def outage(results: list[BotResult]) -> None:
            await _until_all_joined(results)
            await asyncio.sleep(2.0)
            before = _frames(results)
            await asyncio.to_thread(fault_on)
            t0 = time.monotonic()
            held_at = None
            max_pending = 0
            while time.monotonic() - t0 < down:
                st = health(srv.base)["storage"]
                max_pending = max(max_pending, st["pending"])
                if held_at is None and st["sessions_held"] == sessions:
                    held_at = time.monotonic() - t0
                    frames_at_hold = _frames(results)
                await asyncio.sleep(0.1)
            timeline["held_after_s"] = None if held_at is None else round(held_at, 2)
            timeline["ticks_before_hold"] = None if held_at is None else frames_at_hold - before
            timeline["ticks_while_held"] = (
                None if held_at is None else _frames(results) - frames_at_hold
            )
            timeline["max_pending_rows"] = max_pending
            timeline["health_while_held"] = health(srv.base)["status"]
            timeline["last_error"] = health(srv.base)["storage"]["last_error"]
            await asyncio.to_thread(fault_off)
            t1 = time.monotonic()
            frozen = _frames(results)
            end = t1 + 30
            while _frames(results) < frozen + sessions * 10 and time.monotonic() < end:
                await asyncio.sleep(0.05)
            timeline["resumed_s_after_restart"] = round(time.monotonic() - t1, 2)

        results = asyncio.run(_drive(_bots(srv.base, seconds), sessions, outage))
    return {
        **count_found(url, results),
        **timeline,
        "errors": _errors(results),
        "down_s": down,
        "bound_s": bound_s,
    }


def sigkill_run(
    workdir: Path,
    *,
    sessions: int,
    seconds: float,
    batch_size: int = 256,
    flush_interval: float = 1.0,
    database_url: str | None = None,
    name: str = "sigkill",
) -> dict[str, Any]:
    """Bots for ``seconds``, then SIGKILL of the server process; returns the database URL,
    the bots' results and the write settings (SQLite in ``workdir`` unless
    ``database_url``)."""
    url = database_url or migrate(f"sqlite:///{workdir / (name + '.db')}")
    env = {
        "RGAME_WRITE_BATCH_SIZE": str(batch_size),
        "RGAME_WRITE_INTERVAL_SECONDS": str(flush_interval),
    }
    with _server(url, workdir, name, env) as srv:

        async def kill(results: list[BotResult]) -> None:
            await _until_all_joined(results)
            await asyncio.sleep(seconds)
            os.kill(server_process(srv), signal.SIGKILL)

        results = asyncio.run(_drive(_bots(srv.base, seconds + 60, end=False), sessions, kill))
    return {
        "database_url": url,
        "results": results,
        "batch_size": batch_size,
        "flush_interval": flush_interval,
    }


def case_sigkill(
    pg: Any,
    workdir: Path,
    sessions: int,
    kills: int,
    seconds: float,
    seed: int = 0,
    batch: int = 256,
    interval: float = 1.0,
) -> dict[str, Any]:
    url = migrate(pg.create_database("rgame_faults"))
    rng = np.random.default_rng(seed)
    runs = []
    for i in range(kills):
        t = float(rng.uniform(0.5 * seconds, 1.5 * seconds))
        run = sigkill_run(
            workdir,
            sessions=sessions,
            seconds=t,
            batch_size=batch,
            flush_interval=interval,
            database_url=url,
            name=f"sigkill{i}",
        )
        found = count_found(url, run["results"])
        runs.append(
            {"after_s": round(t, 2), **{k: v for k, v in found.items() if k != "per_session"}}
        )
        print(
            f"  kill {i + 1}/{kills} after {t:.1f} s: seen {found['ticks_seen']}, lost "
            f"{found['ticks_lost']} ticks, acked {found['actions_acked']} found "
            f"{found['actions_found']}",
            flush=True,
        )
    rate = sessions * TICK_HZ
    bound_rows = min(round(rate * (interval + FLUSH_POLL_S)), batch + round(rate * FLUSH_POLL_S))
    lost = [r["ticks_lost"] for r in runs]
    return {
        "kills": kills,
        "sessions": sessions,
        "batch_size": batch,
        "flush_interval_s": interval,
        "bound_rows": bound_rows,
        "bound_note": "rows buffered at the kill: min(rate*(interval+poll), batch+rate*poll); "
        "plus a flush in flight",
        "ticks_lost_max": max(lost),
        "ticks_lost_mean": round(float(np.mean(lost)), 1),
        "ticks_lost_max_s": round(max(lost) / rate, 3),
        "gaps": sum(r["gaps"] for r in runs),
        "actions_lost_max": max(r["actions_acked"] - r["actions_found"] for r in runs),
        "actions_duplicated": sum(r["actions_duplicated"] for r in runs),
        "runs": runs,
    }


def _print(name: str, r: dict[str, Any]) -> None:
    keys = [k for k in r if k not in ("per_session", "runs")]
    print(f"{name}: " + ", ".join(f"{k}={r[k]}" for k in keys), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.faults_storage",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--cases", default=",".join(CASES), help="comma-separated, of " + ", ".join(CASES)
    )
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=30.0, help="bot run per case")
    ap.add_argument("--down", type=float, default=10.0, help="pg_restart outage (s)")
    ap.add_argument("--bound-seconds", type=float, default=3.0, help="pg_down_long bound (s)")
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--batch-size", type=int, default=256, help="sigkill: write batch")
    ap.add_argument("--interval", type=float, default=1.0, help="sigkill: write interval (s)")
    ap.add_argument("--quick", action="store_true", help="short runs (development)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    if bad := set(cases) - set(CASES):
        ap.error(f"unknown cases {sorted(bad)}")
    if args.quick:
        args.seconds, args.down, args.kills = 10.0, 3.0, 2
    out: dict[str, Any] = {"sessions": args.sessions, "load_1min": round(os.getloadavg()[0], 2)}
    db_servers = load_db_servers()
    with (
        tempfile.TemporaryDirectory(prefix="rgame-faults-") as tmp,
        db_servers.running_postgres() as pg,
    ):
        workdir = Path(tmp)
        for case in cases:
            t0 = time.monotonic()
            if case == "baseline":
                r = case_baseline(pg, workdir, args.sessions, args.seconds)
            elif case == "pg_restart":
                r = case_pg_restart(
                    pg, workdir, args.sessions, max(args.seconds, args.down + 6), args.down
                )
            elif case in ("pg_down_long", "pg_readonly"):
                down = max(args.down, 2 * args.bound_seconds + 2)
                r = case_pg_down_long(
                    pg,
                    workdir,
                    args.sessions,
                    down + 10,
                    down,
                    args.bound_seconds,
                    read_only=case == "pg_readonly",
                )
            else:
                r = case_sigkill(
                    pg,
                    workdir,
                    args.sessions,
                    args.kills,
                    min(args.seconds, 6.0),
                    batch=args.batch_size,
                    interval=args.interval,
                )
            r["wall_s"] = round(time.monotonic() - t0, 1)
            _print(case, r)
            r.pop("per_session", None)
            out[case] = r
    base = out.get("baseline")
    if base and base["actions_acked"]:
        out["baseline_actions_found_ratio"] = round(
            base["actions_found"] / base["actions_acked"], 4
        )
    for case in ("pg_restart", "pg_down_long", "pg_readonly"):
        r = out.get(case)
        if r and r["actions_acked"]:
            r["actions_found_ratio"] = round(r["actions_found"] / r["actions_acked"], 4)
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
