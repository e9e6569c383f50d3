"""Process-side faults against a real server, counting acknowledged vs stored samples:
``python -m bench.faults_process [--quick] [--json] [--cases kill,sigterm,learner]``.

Each case starts ``uvicorn backend.main:app`` (:func:`backend.local_server.local_server`,
SQLite in a temp directory) and drives AIBO + UGS sessions with :class:`FaultClient`, a
websocket demonstrator that answers every frame with the hand-coded controller (as the
bots do, :class:`backend.bots.Teacher`) and records every ``ack``. Afterwards
:func:`audit` reads the ``samples`` table and classifies every acknowledged action:

``found``
    a stored tick carries it (``frame_answered`` = the frame it answered, the same action);
``superseded``
    a newer acknowledged action was taken in before the tick that would have applied it
    (the server applies the newest action at each tick, by design). An ack's ``tick`` is
    the tick counter when the action arrived; one that arrives while tick t is being
    stepped is applied at t + 1, so acks of ticks t and t + 1 compete;
``released``
    acknowledged on a connection the client dropped or closed, at or after the last frame
    that connection received: the disconnect released control before that tick ran (by
    design: a client that leaves lets go);
``after_last_tick``
    the session stopped (shutdown, failure, end) before the tick that would have applied
    it ran (ack tick ≥ the last stored tick);
``stale``
    older than the hold limit (``RGAME_HOLD_MAX_AGE_TICKS``) when taken in;
``missing``
    none of these: a loss. Every case expects 0.

The audit also checks that each session's ticks are stored exactly once and contiguous
from 0 (``gaps``), across reconnects, and that every frame a client was sent is covered
(the tick before it is stored).

Cases:

``kill``
    8 sessions for ``--seconds`` (60; 12 with ``--quick``); every 1–3 s a random client's
    TCP connection is dropped without a close frame (``transport.abort()``); most reconnect
    within the grace period (same session, frames continue), some do not: their sessions
    pause after the grace period and are ended after the idle period, learner saved.
``sigterm``
    8 sessions, 2 of them ROGER (worker processes), for a few seconds; then SIGTERM to the
    server's ``timeout`` wrapper, which (like Ctrl-C or systemd) signals the whole process
    group, ROGER workers included. Reported: the time from the signal to every client's
    ``server_shutting_down`` and to the server's exit, the server's own drain report,
    policies saved per session (ROGER included), acked vs found.
``learner``
    8 sessions: 7 SOGP and one ROGER whose worker process is killed (SIGKILL, found by the
    session's ``learner_pid`` status) after a warm-up (learner exceptions in the event
    loop, the thread pool and the worker are exercised by ``tests/test_fault_process.py``);
    reported: the victim's error code and message, its stored samples, and the others'
    worst tick-lateness p99 over 3 s windows before and after (ratio: the "no lateness
    spike" figure; on a loaded machine both are dominated by the load).

With ``--json`` the last line is one JSON object with one entry per case.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import websockets
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.bots import BotConfig, Teacher, rest, ws_url
from backend.local_server import LocalServer, local_server
from backend.protocol import (
    PROTOCOL_VERSION,
    Ack,
    ErrorMessage,
    Frame,
    Welcome,
    parse_server_message,
)
from backend.storage.models import PlaySession, Policy, SampleRecord

REPO = Path(__file__).resolve().parents[1]
SERVER_LIFETIME_S = 600
HOLD_MAX_AGE = 30  # the server's default RGAME_HOLD_MAX_AGE_TICKS
ADMIN = ("admin", "admin-password-1")


# -- a demonstrator that records its acks and can be killed ---------------------------------
@dataclass
class Connection:
    """One websocket connection of a client: the newest frame it received, and whether it
    was dropped (``abort``) rather than closed by the server."""

    index: int
    last_frame: int = -1
    frames: int = 0
    aborted: bool = False
    left: bool = False  # the client ended it (abort or close): control was released
    closed_by: str | None = None  # the fatal error code that ended it, if any


@dataclass
class AckRecord:
    seq: int
    tick: int
    frame: int
    action: list[float]
    conn: int


@dataclass(eq=False)  # identity: clients go in sets
class FaultClient:
    """A guest with one session; :meth:`connect`, :meth:`play`, :meth:`abort`."""

    base: str
    controller: str = "ugs"
    learner: str = "sogp"
    seed: int = 0
    learner_params: dict[str, Any] | None = None
    token: str | None = None
    session_id: str | None = None
    acks: list[AckRecord] = field(default_factory=list)
    conns: list[Connection] = field(default_factory=list)
    errors: list[ErrorMessage] = field(default_factory=list)
    frame_ids: list[int] = field(default_factory=list)
    fatal_at: float | None = None  # monotonic time of the fatal error, if one came
    _ws: Any = None
    _seq: int = 0
    _sent: dict[int, tuple[int, list[float]]] = field(default_factory=dict)
    _teacher: Teacher | None = None

    async def create(self) -> str:
        login = await rest(f"{self.base}/api/auth/guest", "POST", {})
        self.token = login["access_token"]
        body: dict[str, Any] = {
            "platform": "aibo",
            "task": self.controller,
            "learner_kind": self.learner,
            "seed": self.seed,
        }
        if self.learner_params is not None:
            body["learner_params"] = self.learner_params
        sess = await rest(f"{self.base}/api/sessions", "POST", body, self.token)
        self.session_id = sess["id"]
        return self.session_id

    async def connect(self) -> Welcome:
        assert self.session_id is not None
        ws = await websockets.connect(ws_url(self.base, f"/ws/sessions/{self.session_id}"))
        hello = {"type": "hello", "version": PROTOCOL_VERSION, "token": self.token}
        await ws.send(json.dumps(hello))
        welcome = parse_server_message(await ws.recv())
        if not isinstance(welcome, Welcome):
            raise RuntimeError(f"join refused: {welcome!r}")
        cfg = BotConfig(controller=self.controller)
        rng = np.random.default_rng([self.seed, len(self.conns)])
        self._teacher = Teacher(cfg, welcome, rng)
        self.conns.append(Connection(len(self.conns)))
        self._ws = ws  # only now: a player loop may pick it up at once
        return welcome

    def abort(self) -> None:
        """Drop the TCP connection without a websocket close (a killed client)."""
        if self._ws is not None:
            self.conns[-1].aborted = self.conns[-1].left = True
            self._ws.transport.abort()
            self._ws = None

    async def close(self) -> None:
        if self._ws is not None:
            ws, self._ws = self._ws, None
            self.conns[-1].left = True
            with contextlib.suppress(Exception):
                await ws.close()

    @property
    def connected(self) -> bool:
        return self._ws is not None

    async def play(self, seconds: float) -> bool:
        """Answer frames for ``seconds``; False if the connection ended meanwhile."""
        ws, conn, stop = self._ws, self.conns[-1], time.monotonic() + seconds
        assert ws is not None and self._teacher is not None
        while (left := stop - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                return True
            except (websockets.ConnectionClosed, OSError):
                if self._ws is ws:
                    self._ws = None
                return False
            msg = parse_server_message(raw)
            if isinstance(msg, Frame):
                conn.last_frame, conn.frames = msg.frame, conn.frames + 1
                self.frame_ids.append(msg.frame)
                action = self._teacher.act(msg)
                self._seq += 1
                self._sent[self._seq] = (msg.frame, action)
                text = json.dumps(
                    {
                        "type": "action",
                        "frame": msg.frame,
                        "action": action,
                        "mode": "hold",
                        "seq": self._seq,
                    }
                )
                try:
                    await ws.send(text)
                except (websockets.ConnectionClosed, OSError):
                    self._ws = None
                    return False
            elif isinstance(msg, Ack):
                sent = self._sent.pop(msg.seq, None)
                if sent is not None:
                    frame, action = sent
                    self.acks.append(AckRecord(msg.seq, msg.tick, frame, action, conn.index))
            elif isinstance(msg, ErrorMessage):
                self.errors.append(msg)
                if msg.fatal:
                    self.fatal_at = time.monotonic()
                    conn.closed_by = msg.code.value
        return True

    async def play_until_closed(self, timeout: float) -> bool:
        """Play until the server closes the connection; True if it did within ``timeout``."""
        end = time.monotonic() + timeout
        while self._ws is not None and time.monotonic() < end:
            if not await self.play(min(0.5, end - time.monotonic())):
                return True
        return self._ws is None


# -- the audit ------------------------------------------------------------------------------
def _rows(engine: Any, public_id: str) -> tuple[PlaySession | None, list[Any], list[Policy]]:
    with Session(engine) as db:
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == public_id))
        if sess is None:
            return None, [], []
        rows = db.execute(
            select(SampleRecord.tick, SampleRecord.frame_answered, SampleRecord.demonstrator_action)
            .where(SampleRecord.session_id == sess.id)
            .order_by(SampleRecord.tick)
        ).all()
        policies = list(db.scalars(select(Policy).where(Policy.session_id == sess.id)))
        db.expunge_all()
    return sess, list(rows), policies


def audit(database_url: str, client: FaultClient, hold_max_age: int = HOLD_MAX_AGE) -> dict:
    """Acknowledged actions of ``client`` vs the stored ticks (module docstring)."""
    assert client.session_id is not None
    engine = create_engine(database_url)
    try:
        sess, rows, policies = _rows(engine, client.session_id)
    finally:
        engine.dispose()
    ticks = np.array([r.tick for r in rows], dtype=np.int64)
    n = len(ticks)
    gaps = int(n and (ticks[-1] + 1 - n)) if n else 0
    duplicates = int(n - len(np.unique(ticks)))
    stored: dict[int, list[np.ndarray]] = {}
    for r in rows:
        if r.frame_answered is not None and r.demonstrator_action is not None:
            stored.setdefault(int(r.frame_answered), []).append(np.asarray(r.demonstrator_action))
    last_tick = int(ticks[-1]) if n else -1
    newest_at_tick: dict[int, int] = {}
    for a in client.acks:
        newest_at_tick[a.tick] = max(newest_at_tick.get(a.tick, -1), a.frame)
    out = dict.fromkeys(
        ("found", "superseded", "released", "after_last_tick", "stale", "missing"), 0
    )
    missing: list[dict] = []
    for a in client.acks:
        cands = stored.get(a.frame, ())
        if any(np.allclose(c, a.action, atol=1e-5) for c in cands):
            out["found"] += 1
        elif max(newest_at_tick[a.tick], newest_at_tick.get(a.tick + 1, -1)) > a.frame:
            out["superseded"] += 1
        elif a.tick >= last_tick:
            out["after_last_tick"] += 1
        elif client.conns[a.conn].left and a.tick >= client.conns[a.conn].last_frame - 1:
            out["released"] += 1
        elif a.tick - a.frame > hold_max_age:
            out["stale"] += 1
        else:
            out["missing"] += 1
            if len(missing) < 5:
                c = client.conns[a.conn]
                missing.append(
                    {
                        "seq": a.seq,
                        "tick": a.tick,
                        "frame": a.frame,
                        "conn": a.conn,
                        "conn_last_frame": c.last_frame,
                    }
                )
    frames_uncovered = sum(1 for f in set(client.frame_ids) if f > 0 and f - 1 > last_tick)
    return {
        "session": client.session_id,
        "state": None if sess is None else sess.state.value,
        "acked": len(client.acks),
        **out,
        "ticks_stored": n,
        "gaps": gaps,
        "duplicates": duplicates,
        "frames_uncovered": frames_uncovered,
        "connections": len(client.conns),
        "missing_examples": missing,
        "policies": [
            {"id": p.id, "kind": p.kind, "points_seen": p.points_seen, **(p.meta or {})}
            for p in policies
        ],
    }


def total(audits: list[dict]) -> dict[str, int]:
    keys = ("acked", "found", "superseded", "released", "after_last_tick", "stale", "missing")
    out = {k: sum(a[k] for a in audits) for k in keys}
    out["gaps"] = sum(a["gaps"] for a in audits)
    out["duplicates"] = sum(a["duplicates"] for a in audits)
    out["frames_uncovered"] = sum(a["frames_uncovered"] for a in audits)
    return out


# -- server plumbing ------------------------------------------------------------------------
def migrated_sqlite(tmp: Path) -> str:
    from alembic import command
    from alembic.config import Config

    url = f"sqlite:///{tmp / 'faults.db'}"
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url)
    command.upgrade(cfg, "head")
    return url


def server_env(**settings: Any) -> dict[str, str]:
    env = {
        "SECRET_KEY": "faults-bench-secret-0123456789abcdef",
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
    }
    env.update({f"RGAME_{k.upper()}": str(v) for k, v in settings.items()})
    return env


def exited(pid: int) -> bool:
    """True once ``pid`` has ended (gone, or a zombie its parent has not reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def drain_report(log: Path) -> dict | None:
    """The server's ``drain done: {...}`` log line, parsed."""
    for line in reversed(log.read_text(errors="replace").splitlines()):
        if "drain done: " in line:
            return json.loads(line.split("drain done: ", 1)[1])
    return None


async def live_status(base: str, client: FaultClient) -> dict | None:
    try:
        out = await rest(f"{base}/api/sessions/{client.session_id}", token=client.token)
    except OSError:
        return None
    return out.get("live")


async def wait_state(base: str, client: FaultClient, state: str, timeout: float) -> float | None:
    """Seconds until the session's state is ``state`` (polled over REST), None if never."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        out = await rest(f"{base}/api/sessions/{client.session_id}", token=client.token)
        if out["state"] == state:
            return time.monotonic() - t0
        await asyncio.sleep(0.1)
    return None


# -- cases ----------------------------------------------------------------------------------
async def _kill_case(server: LocalServer, url: str, args: argparse.Namespace) -> dict:
    rng = random.Random(args.seed)
    clients = [FaultClient(server.base, seed=args.seed * 100 + i) for i in range(args.sessions)]
    for c in clients:
        await c.create()
        await c.connect()
    stop = time.monotonic() + args.seconds
    kills = reconnects = abandoned = 0
    abandoned_clients: list[FaultClient] = []
    watchers: list[asyncio.Future[dict[str, float | None]]] = []

    async def watch(c: FaultClient, t0: float) -> dict[str, float | None]:
        """Seconds from the drop until the session was first seen paused, then ended."""
        seen: dict[str, float | None] = {"paused": None, "ended": None}
        limit = args.grace + args.idle + 30
        while seen["ended"] is None and time.monotonic() - t0 < limit:
            out = await rest(f"{server.base}/api/sessions/{c.session_id}", token=c.token)
            if out["state"] in seen and seen[out["state"]] is None:
                seen[out["state"]] = round(time.monotonic() - t0, 2)
            await asyncio.sleep(0.2)
        return seen

    async def player(c: FaultClient) -> None:
        while time.monotonic() < stop and c in active:
            if c.connected:
                await c.play(min(0.25, max(0.0, stop - time.monotonic())))
            else:
                await asyncio.sleep(0.05)

    async def chaos() -> None:
        nonlocal kills, reconnects, abandoned
        while time.monotonic() < stop - 2:
            await asyncio.sleep(rng.uniform(1.0, 3.0))
            victims = [c for c in active if c.connected]
            if not victims:
                continue
            c = rng.choice(victims)
            c.abort()
            kills += 1
            if rng.random() < 0.8 or len(abandoned_clients) >= 2:
                await asyncio.sleep(rng.uniform(0.05, 0.8 * args.grace))
                await c.connect()
                reconnects += 1
            else:  # gone for good: its session must pause, then end (idle)
                active.discard(c)
                abandoned_clients.append(c)
                watchers.append(asyncio.ensure_future(watch(c, time.monotonic())))
                abandoned += 1

    active = set(clients)
    await asyncio.gather(chaos(), *(player(c) for c in clients))
    await asyncio.gather(*(c.close() for c in clients))
    # The abandoned sessions pause after the grace period and end after the idle period.
    abandoned_times = list(await asyncio.gather(*watchers))
    for c in clients:
        if c not in abandoned_clients:
            await rest(f"{server.base}/api/sessions/{c.session_id}/end", "POST", {}, c.token)
    await asyncio.sleep(1.5)  # the writer's next flush
    audits = [audit(url, c) for c in clients]
    return {
        "case": "kill",
        "sessions": len(clients),
        "seconds": args.seconds,
        "kills": kills,
        "reconnects": reconnects,
        "abandoned": abandoned,
        "abandoned_paused_ended_after_s": abandoned_times,
        "abandoned_saved_by": [
            [p.get("saved_by") for p in a["policies"]]
            for a, c in zip(audits, clients, strict=True)
            if c in abandoned_clients
        ],
        "connections_per_session_max": max(a["connections"] for a in audits),
        **total(audits),
    }


async def _sigterm_case(server: LocalServer, url: str, args: argparse.Namespace) -> dict:
    n_roger = 2
    clients = [
        FaultClient(
            server.base,
            learner="roger" if i < n_roger else "sogp",
            learner_params={"particles": 5} if i < n_roger else None,
            seed=args.seed * 100 + i,
        )
        for i in range(args.sessions)
    ]
    for c in clients:
        await c.create()
        await c.connect()
    await asyncio.gather(*(c.play(args.warmup) for c in clients))
    players = [asyncio.ensure_future(c.play_until_closed(60)) for c in clients]
    t0 = time.monotonic()
    os.kill(server.pid, signal.SIGTERM)  # the timeout wrapper: it signals the whole group
    closed = await asyncio.gather(*players)
    told = [c.fatal_at - t0 for c in clients if c.fatal_at is not None]
    while not exited(server.pid) and time.monotonic() - t0 < 60:
        await asyncio.sleep(0.05)
    exit_s = time.monotonic() - t0
    audits = [audit(url, c) for c in clients]
    codes = sorted({e.code.value for c in clients for e in c.errors if e.fatal})
    saved = [a for a in audits if any(p.get("saved_by") == "shutdown" for p in a["policies"])]
    return {
        "case": "sigterm",
        "sessions": len(clients),
        "roger_sessions": n_roger,
        "closed_by_server": sum(closed),
        "fatal_codes": codes,
        "told_p50_s": round(float(np.median(told)), 3) if told else None,
        "told_max_s": round(max(told), 3) if told else None,
        "exit_s": round(exit_s, 3),
        "policies_saved": len(saved),
        "roger_policies_saved": sum(
            any(p["kind"] == "roger" and p.get("saved_by") == "shutdown" for p in a["policies"])
            for a in audits
        ),
        "sessions_ended": sum(a["state"] == "ended" for a in audits),
        "server_drain": drain_report(server.log),
        "messages": sorted({e.message for c in clients[:1] for e in c.errors if e.fatal}),
        **total(audits),
    }


def _lateness(statuses: list[dict | None]) -> float | None:
    p99 = [s["tick_lateness_ms"]["p99"] for s in statuses if s and s["tick_lateness_ms"]["p99"]]
    return round(max(p99), 3) if p99 else None


async def _learner_case(server: LocalServer, url: str, args: argparse.Namespace) -> dict:
    others = [FaultClient(server.base, seed=args.seed * 100 + i) for i in range(args.sessions - 1)]
    victim = FaultClient(
        server.base, learner="roger", learner_params={"particles": 5}, seed=args.seed
    )
    for c in [*others, victim]:
        await c.create()
        await c.connect()
    window = 3.2  # status() keeps the last 90 ticks: 3 s

    async def phase() -> float | None:
        await asyncio.gather(*(c.play(window) for c in [*others, victim] if c.connected))
        return _lateness([await live_status(server.base, c) for c in others])

    before = [await phase() for _ in range(max(1, round(args.warmup / window)))]
    st = await live_status(server.base, victim)
    assert st is not None and st["learner_pid"], st
    t_kill = time.monotonic()
    os.kill(st["learner_pid"], signal.SIGKILL)
    after = [await phase()]
    ticks_before = [s["ticks"] for s in [await live_status(server.base, c) for c in others] if s]
    after.append(await phase())
    ticks_after = [s["ticks"] for s in [await live_status(server.base, c) for c in others] if s]
    for c in others:
        await rest(f"{server.base}/api/sessions/{c.session_id}/end", "POST", {}, c.token)
        await c.close()
    await asyncio.sleep(1.5)
    va = audit(url, victim)
    err = next((e for e in victim.errors if e.fatal), None)
    audits = [audit(url, c) for c in others]
    base = round(float(np.median([b for b in before if b is not None])), 3) if any(before) else None
    worst = max((a for a in after if a is not None), default=None)
    return {
        "case": "learner",
        "sessions": args.sessions,
        "victim_error_code": None if err is None else err.code.value,
        "victim_error_after_s": None
        if victim.fatal_at is None
        else round(victim.fatal_at - t_kill, 3),
        "victim_message": None if err is None else err.message,
        "victim_state": va["state"],
        "victim_ticks_stored": va["ticks_stored"],
        "victim_missing": va["missing"],
        "victim_policies": len(va["policies"]),
        "others_running": sum(b < a for b, a in zip(ticks_before, ticks_after, strict=False)),
        "others_lateness_p99_before_ms": base,
        "others_lateness_p99_after_ms": worst,
        "lateness_ratio": None if not (base and worst) else round(worst / base, 2),
        **total([*audits, va]),
    }


CASES = {"kill": _kill_case, "sigterm": _sigterm_case, "learner": _learner_case}


def run_case(name: str, args: argparse.Namespace) -> dict:
    settings: dict[str, Any] = {
        "reconnect_grace_seconds": args.grace,
        "idle_end_seconds": args.idle,
        "shutdown_drain_seconds": args.drain,
    }
    with tempfile.TemporaryDirectory(prefix="rgame-faults-") as d:
        tmp = Path(d)
        url = migrated_sqlite(tmp)
        with local_server(
            url, tmp / "server.log", env=server_env(**settings), lifetime_s=SERVER_LIFETIME_S
        ) as server:
            out = asyncio.run(CASES[name](server, url, args))
        out["load_1min"] = round(os.getloadavg()[0], 2)
        return out


def _print(r: dict) -> None:
    keys = ("acked", "found", "superseded", "released", "after_last_tick", "stale", "missing")
    head = "  ".join(f"{k} {r[k]}" for k in keys)
    print(f"[{r['case']}] {head}  gaps {r['gaps']}  duplicates {r['duplicates']}")
    rest_ = {k: v for k, v in r.items() if k not in keys and k not in ("case", "gaps")}
    for k, v in rest_.items():
        print(f"    {k}: {v}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.faults_process",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--cases", default="kill,sigterm,learner")
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=60.0, help="kill case duration")
    ap.add_argument("--warmup", type=float, default=6.0, help="play before the fault")
    ap.add_argument("--grace", type=float, default=3.0, help="RGAME_RECONNECT_GRACE_SECONDS")
    ap.add_argument("--idle", type=float, default=3.0, help="RGAME_IDLE_END_SECONDS")
    ap.add_argument("--drain", type=float, default=8.0, help="RGAME_SHUTDOWN_DRAIN_SECONDS")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="12 s kill case, 3 s warm-up")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds, args.warmup = min(args.seconds, 12.0), min(args.warmup, 3.0)
    names = [n.strip() for n in args.cases.split(",") if n.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown or args.sessions < 2:
        ap.error(f"unknown case(s) {unknown}; known: {sorted(CASES)}; --sessions >= 2")
    t0 = time.monotonic()
    results = {}
    for name in names:
        print(f"-- {name}", file=sys.stderr, flush=True)
        results[name] = r = run_case(name, args)
        _print(r)
    summary = {
        "cases": results,
        "missing": sum(r["missing"] for r in results.values()),
        "seconds": round(time.monotonic() - t0, 1),
    }
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["missing"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
