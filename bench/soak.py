"""Soak: bots that come and go for a long time; memory over time and every acknowledged
action in the log exactly once: ``python -m bench.soak [--minutes M] [--sessions N]
[--learner sogp] [--grace S] [--database sqlite|postgresql] [--seed K] [--json]``.

A real server (:func:`bench.session_ramp.serve`, reconnect grace period ``--grace``
seconds, default 2) is driven by ``--sessions`` concurrent bots. Each bot (a guest) creates
an AIBO session and repeats at random: join over the websocket, answer every frame with the
UGS hand-coded controller for 0.5–8 s, then drop the connection (half of the time an abrupt
TCP abort, otherwise a clean close) and stay away for 0–2 grace periods, so it rejoins
both within the grace period (the session kept running) and after it (the session paused;
the join resumes it). After a connection, with probability 0.15, it ends the session and
starts a new one. Every ``action`` carries a ``seq`` unique within its session, and the bot
records every ``ack`` it receives (``seq``, ``tick``, ``frame``). Before ending a session the
bot waits, still joined, for a frame two ticks past the newest ack, so the tick that takes
in that action has been logged.

Exactly once. The server logs, in each tick's ``info``, the seqs of the actions it took in
since the previous tick's arbitration (``action_seqs``) and the seq of the action the
demonstrator gave that arbitration (``demonstrator_seq``; see ``backend/sessions/live.py``).
An acknowledged action **appears** in the log when its seq is in the ``action_seqs`` of a
row of its session: that row is the tick whose arbitration first saw it. It is *applied*
when that row's ``demonstrator_seq`` is the same seq (then ``frame_answered`` must be the
acked frame), *superseded* otherwise (a newer answer came in before that tick, an episode
reset or released control dropped it) — so the log says what happened to every action,
applied or not. After the run (the server stopped, so every buffered tick is flushed) the
database is read and each acknowledged seq counted: found exactly once, missing (in no
row) or duplicated (in more than one); also whether any row lists it before the ack's
tick, any applied row names another frame, and whether any session's ticks have gaps.

Memory. Every ``--sample-seconds`` (default 10) the RSS and PSS of the server process tree
(:mod:`bench.process_tree`) is recorded; a least-squares line over the samples after the
warm-up (the first fifth of the run, at most 2 min) gives the slope in MB/min with its
standard error, and a second line over the second half of the run. The criterion: memory
is **flat** when ``|slope| ≤ 2·SE`` (no trend distinguishable from the noise of sessions
coming and going); a server that warms up slowly (caches, allocator arenas) is flat over
the second half only, a leak over neither.

With ``--json`` the last line is one object ``{"acked", "found_once", "missing",
"duplicated", "memory": {...}, ...}``; the exit status is 1 if anything is missing or
duplicated.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from sqlalchemy import create_engine, select

from backend.bots import BotConfig, Teacher, rest, ws_url
from backend.protocol import (
    PROTOCOL_VERSION,
    Ack,
    ErrorMessage,
    Frame,
    Welcome,
    parse_server_message,
)
from backend.storage.models import PlaySession, SampleRecord
from bench.process_tree import tree_memory
from bench.session_ramp import postgres_available, serve, throwaway_postgres

CONNECTED_S = (0.5, 8.0)  # a connection lasts this long (uniform)
END_PROBABILITY = 0.15  # after a connection: end the session and start a new one
ABORT_PROBABILITY = 0.5  # a disconnect is an abrupt TCP abort, otherwise a clean close
DRAIN_TIMEOUT_S = 5.0


@dataclass
class SessionLog:
    """What one bot saw of one session."""

    public_id: str
    acks: dict[int, tuple[int, int | None]] = field(default_factory=dict)  # seq -> tick, frame
    duplicate_acks: int = 0
    sent: int = 0


@dataclass
class SoakRun:
    sessions: list[SessionLog] = field(default_factory=list)
    memory: list[tuple[float, float, float | None, int]] = field(default_factory=list)
    connects: int = 0
    aborts: int = 0
    closes: int = 0
    rejoins_within_grace: int = 0
    rejoins_after_grace: int = 0
    sessions_ended: int = 0
    errors: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0


async def _join(ws: Any, token: str) -> Welcome:
    hello = {"type": "hello", "version": PROTOCOL_VERSION, "token": token, "client": "rgame-soak"}
    await ws.send(json.dumps(hello))
    welcome = parse_server_message(await ws.recv())
    if not isinstance(welcome, Welcome):
        raise RuntimeError(f"expected welcome, got {welcome!r}")
    return welcome


def _record(msg: Any, log: SessionLog, run: SoakRun) -> None:
    if isinstance(msg, Ack):
        if msg.seq in log.acks:
            log.duplicate_acks += 1
        log.acks[msg.seq] = (msg.tick, msg.frame)
    elif isinstance(msg, ErrorMessage):
        run.errors[msg.code.value] += 1


async def _connection(
    api: str,
    token: str,
    log: SessionLog,
    seq: list[int],
    cfg: BotConfig,
    rng: np.random.Generator,
    run: SoakRun,
    seconds: float,
    drain: bool,
) -> None:
    """One websocket connection: answer frames for ``seconds``; then either drain (wait
    for a frame two ticks past the newest ack, close cleanly) or drop the connection."""
    async with websockets.connect(ws_url(api, f"/ws/sessions/{log.public_id}")) as ws:
        run.connects += 1
        teacher = Teacher(cfg, await _join(ws, token), rng)
        stop_at = time.monotonic() + seconds
        while (left := stop_at - time.monotonic()) > 0:
            try:
                msg = parse_server_message(await asyncio.wait_for(ws.recv(), timeout=left))
            except TimeoutError:
                break
            _record(msg, log, run)
            if isinstance(msg, Frame):
                seq[0] += 1
                action = {
                    "type": "action",
                    "frame": msg.frame,
                    "action": teacher.act(msg),
                    "mode": "hold",
                    "seq": seq[0],
                }
                await ws.send(json.dumps(action))
                log.sent += 1
            elif isinstance(msg, ErrorMessage) and msg.fatal:
                return
        if drain:
            deadline = time.monotonic() + DRAIN_TIMEOUT_S
            while time.monotonic() < deadline:
                target = max((t for t, _ in log.acks.values()), default=-1) + 2
                msg = parse_server_message(await asyncio.wait_for(ws.recv(), DRAIN_TIMEOUT_S))
                _record(msg, log, run)
                if isinstance(msg, Frame) and msg.frame >= target:
                    break
            else:
                run.errors["drain_timeout"] += 1
            run.closes += 1
            return
        if rng.random() < ABORT_PROBABILITY:
            run.aborts += 1
            ws.transport.abort()  # no close handshake: the server sees the socket die
        else:
            run.closes += 1


async def _bot(
    index: int,
    api: str,
    stop_at: float,
    cfg: BotConfig,
    grace: float,
    run: SoakRun,
    connected_s: tuple[float, float],
) -> None:
    rng = np.random.default_rng([cfg.seed, index])
    token = (await rest(f"{api}/api/auth/guest", "POST", {}))["access_token"]
    while time.monotonic() < stop_at:
        body = {"platform": "aibo", "task": "ugs", "seed": int(rng.integers(2**31))}
        body["learner_kind"] = cfg.learner or "sogp"
        sess = await rest(f"{api}/api/sessions", "POST", body, token)
        log = SessionLog(sess["id"])
        run.sessions.append(log)
        seq = [0]
        while True:
            left = stop_at - time.monotonic()
            final = left <= connected_s[1] or rng.random() < END_PROBABILITY
            seconds = float(rng.uniform(*connected_s))
            if left <= connected_s[1]:
                seconds = max(0.2, left)
            try:
                await _connection(api, token, log, seq, cfg, rng, run, seconds, drain=final)
            except (OSError, websockets.WebSocketException) as exc:
                run.errors[type(exc).__name__] += 1
            if final:
                break
            away = float(rng.uniform(0.0, 2.0 * grace))
            if away < grace:
                run.rejoins_within_grace += 1
            else:
                run.rejoins_after_grace += 1
            await asyncio.sleep(away)
        await rest(f"{api}/api/sessions/{log.public_id}/end", "POST", {}, token)
        run.sessions_ended += 1


async def soak(
    base: str,
    pid: int,
    *,
    sessions: int,
    seconds: float,
    grace: float,
    learner: str = "sogp",
    seed: int = 0,
    sample_every: float = 10.0,
    connected_s: tuple[float, float] = CONNECTED_S,
    progress: Callable[[str], None] | None = None,
) -> SoakRun:
    """Run ``sessions`` coming-and-going bots against the server at ``base`` (``pid``: its
    ``timeout`` wrapper) for ``seconds``, sampling the process tree's memory every
    ``sample_every`` seconds; each connection lasts ``connected_s`` (uniform) seconds."""
    run = SoakRun()
    cfg = BotConfig(url=base, controller="ugs", learner=learner, seed=seed)
    t0 = time.monotonic()
    stop_at = t0 + seconds

    async def sample() -> None:
        while True:
            m = tree_memory(pid)
            t = time.monotonic() - t0
            run.memory.append((t, m.rss_mb, m.pss_mb, m.processes))
            if progress is not None:
                acked = sum(len(s.acks) for s in run.sessions)
                progress(
                    f"[{t:7.1f}s] RSS {m.rss_mb:7.1f} MB  PSS {m.pss_mb or 0:7.1f} MB  "
                    f"sessions {len(run.sessions)}  connects {run.connects}  acked {acked}"
                )
            await asyncio.sleep(sample_every)

    sampler = asyncio.create_task(sample())
    outcomes = await asyncio.gather(
        *(_bot(i, base, stop_at, cfg, grace, run, connected_s) for i in range(sessions)),
        return_exceptions=True,
    )
    sampler.cancel()
    m = tree_memory(pid)
    run.memory.append((time.monotonic() - t0, m.rss_mb, m.pss_mb, m.processes))
    for out in outcomes:
        if isinstance(out, BaseException):
            run.errors[f"bot:{type(out).__name__}"] += 1
    run.seconds = time.monotonic() - t0
    return run


def check_log(url: str, run: SoakRun) -> dict[str, Any]:
    """Count every acknowledged action of ``run`` in the ``samples`` table at ``url`` (see
    the module docstring for what *appears*, *applied* and *superseded* mean)."""
    engine = create_engine(url)
    c: Counter[str] = Counter()
    try:
        with engine.connect() as conn:
            for s in run.sessions:
                db_id = conn.scalar(
                    select(PlaySession.id).where(PlaySession.public_id == s.public_id)
                )
                rows = conn.execute(
                    select(SampleRecord.tick, SampleRecord.frame_answered, SampleRecord.info)
                    .where(SampleRecord.session_id == db_id)
                    .order_by(SampleRecord.tick)
                ).all()
                ticks = [r.tick for r in rows]
                if ticks and ticks != list(range(ticks[0], ticks[0] + len(ticks))):
                    c["sessions_with_tick_gaps"] += 1
                c["rows"] += len(rows)
                seen: dict[int, list[tuple[int, int | None, Any]]] = {}
                for r in rows:
                    info = r.info or {}
                    for q in info.get("action_seqs", ()):
                        seen.setdefault(q, []).append((r.tick, r.frame_answered, info))
                c["acked"] += len(s.acks)
                c["duplicate_acks"] += s.duplicate_acks
                c["logged_not_acked"] += len(seen.keys() - s.acks.keys())
                for q, (ack_tick, ack_frame) in s.acks.items():
                    found = seen.get(q, [])
                    if not found:
                        c["missing"] += 1
                        continue
                    if len(found) > 1:
                        c["duplicated"] += 1
                        continue
                    c["found_once"] += 1
                    tick, frame, info = found[0]
                    if tick < ack_tick:
                        c["logged_before_ack_tick"] += 1
                    c["lag_ticks_after_ack"] += tick - ack_tick
                    if info.get("demonstrator_seq") == q:
                        c["applied"] += 1
                        if frame != ack_frame:
                            c["applied_with_other_frame"] += 1
                    else:
                        c["superseded"] += 1
    finally:
        engine.dispose()
    keys = (
        "acked",
        "found_once",
        "missing",
        "duplicated",
        "applied",
        "superseded",
        "logged_not_acked",
        "logged_before_ack_tick",
        "applied_with_other_frame",
        "duplicate_acks",
        "sessions_with_tick_gaps",
        "rows",
    )
    out = {k: c[k] for k in keys}
    out["mean_ticks_ack_to_row"] = (
        round(c["lag_ticks_after_ack"] / c["found_once"], 3) if c["found_once"] else None
    )
    return out


def memory_trend(
    samples: list[tuple[float, float, float | None, int]], warmup_s: float
) -> dict[str, Any]:
    """Least-squares slope (MB/min) and its standard error of RSS (and PSS) after
    ``warmup_s``; ``flat`` is ``|slope| ≤ 2·SE`` of RSS."""
    kept = [s for s in samples if s[0] >= warmup_s]
    out: dict[str, Any] = {
        "samples": len(kept),
        "warmup_s": round(warmup_s, 1),
        "rss_mb_first": round(samples[0][1], 1) if samples else None,
        "rss_mb_after_warmup": round(kept[0][1], 1) if kept else None,
        "rss_mb_last": round(samples[-1][1], 1) if samples else None,
        "rss_mb_max": round(max(s[1] for s in samples), 1) if samples else None,
        "processes_max": max((s[3] for s in samples), default=0),
    }
    for name, idx in (("rss", 1), ("pss", 2)):
        pts = [(s[0], s[idx]) for s in kept if s[idx] is not None]
        slope, se = _fit(pts)
        out[f"{name}_slope_mb_per_min"] = None if slope is None else round(slope, 4)
        out[f"{name}_slope_se"] = None if se is None else round(se, 4)
    s, e = out["rss_slope_mb_per_min"], out["rss_slope_se"]
    out["flat"] = None if s is None or e is None else abs(s) <= 2 * e
    # The same over the second half of the run: a server that only warms up slowly (caches,
    # allocator arenas) is flat there, a leak is not.
    if samples:
        half = samples[-1][0] / 2
        slope, se = _fit([(t, rss) for t, rss, _, _ in samples if t >= max(half, warmup_s)])
        out["second_half_rss_slope_mb_per_min"] = None if slope is None else round(slope, 4)
        out["second_half_rss_slope_se"] = None if se is None else round(se, 4)
        out["second_half_flat"] = None if slope is None or se is None else abs(slope) <= 2 * se
    return out


def _fit(pts: list[tuple[float, float]]) -> tuple[float | None, float | None]:
    if len(pts) < 3:
        return None, None
    t = np.array([p[0] for p in pts]) / 60.0
    y = np.array([p[1] for p in pts])
    tc = t - t.mean()
    sxx = float(tc @ tc)
    if sxx == 0:
        return None, None
    slope = float(tc @ (y - y.mean()) / sxx)
    resid = y - y.mean() - slope * tc
    se = float(np.sqrt((resid @ resid) / (len(pts) - 2) / sxx))
    return slope, se


@contextlib.contextmanager
def _database(kind: str, tmp: Path) -> Iterator[str]:
    if kind == "sqlite":
        yield f"sqlite:///{tmp / 'soak.db'}"
        return
    if not postgres_available():
        raise SystemExit("postgresql: not installed (scripts/ensure_postgres.sh)")
    with throwaway_postgres() as pg:
        yield pg.create_database("rgame_soak")


def main() -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.soak",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--sessions", type=int, default=8, help="concurrent bots")
    ap.add_argument("--learner", default="sogp")
    ap.add_argument("--grace", type=float, default=2.0, help="reconnect grace period, s")
    ap.add_argument("--database", choices=("sqlite", "postgresql"), default="sqlite")
    ap.add_argument("--sample-seconds", type=float, default=10.0, help="memory sampling")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    if not 0.1 <= args.minutes <= 24 * 60:
        ap.error("--minutes must be within [0.1, 1440]")
    if args.sessions < 1:
        ap.error("--sessions must be >= 1")
    if not 0.2 <= args.grace <= 60:
        ap.error("--grace must be within [0.2, 60]")
    seconds = 60.0 * args.minutes
    load0 = os.getloadavg()
    print(
        f"soak: {args.sessions} bots, {args.minutes:g} min, {args.learner}, grace "
        f"{args.grace:g} s, {args.database}; load {load0[0]:.2f}",
        flush=True,
    )
    env = {"RGAME_RECONNECT_GRACE_SECONDS": str(args.grace)}
    with tempfile.TemporaryDirectory(prefix="rgame-soak-") as tmp_name:
        tmp = Path(tmp_name)
        with _database(args.database, tmp) as url:
            with serve(tmp, url, env=env, lifetime_s=seconds + 300) as server:
                run = asyncio.run(
                    soak(
                        server.base,
                        server.pid,
                        sessions=args.sessions,
                        seconds=seconds,
                        grace=args.grace,
                        learner=args.learner,
                        seed=args.seed,
                        sample_every=args.sample_seconds,
                        progress=lambda line: print(line, flush=True),
                    )
                )
            # The server has stopped: its shutdown flushed every buffered tick.
            counts = check_log(url, run)
    memory = memory_trend(run.memory, warmup_s=min(120.0, seconds / 5))
    load1 = os.getloadavg()
    result = {
        **counts,
        "memory": memory,
        "memory_samples": [
            [round(t, 1), round(rss, 1), None if pss is None else round(pss, 1)]
            for t, rss, pss, _ in run.memory
        ],
        "sessions_created": len(run.sessions),
        "sessions_ended": run.sessions_ended,
        "connects": run.connects,
        "aborts": run.aborts,
        "clean_closes": run.closes,
        "rejoins_within_grace": run.rejoins_within_grace,
        "rejoins_after_grace": run.rejoins_after_grace,
        "errors": dict(run.errors),
        "bots": args.sessions,
        "learner": args.learner,
        "database": args.database,
        "grace_seconds": args.grace,
        "seconds": round(run.seconds, 1),
        "load_1min_start": round(load0[0], 2),
        "load_1min_end": round(load1[0], 2),
        "load_5min_end": round(load1[1], 2),
    }
    print(
        f"acked {counts['acked']}: found once {counts['found_once']}, missing "
        f"{counts['missing']}, duplicated {counts['duplicated']} (applied {counts['applied']}, "
        f"superseded {counts['superseded']}; logged but not acked {counts['logged_not_acked']})"
    )
    print(
        f"sessions {len(run.sessions)}, connects {run.connects} (aborts {run.aborts}, clean "
        f"{run.closes}), rejoins within grace {run.rejoins_within_grace} / after "
        f"{run.rejoins_after_grace}, errors {dict(run.errors) or 0}"
    )
    print(
        f"memory RSS {memory['rss_mb_after_warmup']} -> {memory['rss_mb_last']} MB (max "
        f"{memory['rss_mb_max']}), slope {memory['rss_slope_mb_per_min']} ± "
        f"{memory['rss_slope_se']} MB/min after {memory['warmup_s']} s: "
        f"{'flat' if memory['flat'] else 'NOT flat'} (|slope| <= 2 SE); second half "
        f"{memory.get('second_half_rss_slope_mb_per_min')} ± "
        f"{memory.get('second_half_rss_slope_se')} MB/min: "
        f"{'flat' if memory.get('second_half_flat') else 'NOT flat'}; load "
        f"{load0[0]:.2f} -> {load1[0]:.2f}"
    )
    if args.json:
        print(json.dumps(result))
    return 0 if counts["missing"] == 0 and counts["duplicated"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
