"""Admin load against live sessions: ``python -m bench.admin_load [--json] [--sessions N]
[--rounds R] [--windows W] [--history-rows N] [--shards N [--no-baseline]]``.

A real ``uvicorn backend.main:app`` runs in a subprocess on a fresh SQLite file that
already holds one long ended session (``--history-rows`` logged ticks, :func:`seed_history`),
and ``--sessions`` headless bots (:mod:`backend.bots`: a guest each, so no per-user cap
applies; the UGS hand-coded controller answering every frame) teach SOGP sessions on it.
While they tick, the run alternates *quiet* and *admin* phases, ``--rounds`` of each. In an
admin phase one admin client (its own thread, sequential requests) loops over every
dashboard route: stats, users, sessions, demonstrators (with the reliability estimate),
evaluations, leaderboard, policies, every user's and the long session's reaction lag, each
live session's watch view (``/api/admin/sessions/{id}/live``: its status, lag, learner
internals and history), and a full CSV export of the long session, read to its end. A quiet
phase has no admin requests.

Tick lateness comes from the sessions' own status (``GET /api/sessions/{id}``, polled by
the bots' owners in both phases alike, one session after another over 1.5 s, not as one
burst the sessions would feel): each poll gives a session's p99 over its last 90 ticks
(3 s), and each session's polls are 3 s apart, so its windows tile the phase. A phase's
``lateness_p99_ms`` is the mean over sessions and windows of those p99s; the first window
after a phase change is discarded (it straddles the change) and an admin phase ends only
when its last request has finished. ``ticks_over_5ms_pct`` is the exact pooled share of
ticks more than 5 ms late. ``ratio`` is admin over quiet (target ≤ 1.2, and p99 ≤ 5 ms).

With ``--shards N`` the same run is made against the sharded layout (``python -m
backend.cluster``: N session processes, an API-only process and nginx; bots, polls and the
admin client all go through the proxy, which sends the dashboard — the watch views too,
answered from the snapshots the shards publish — to the API process and each session's own
requests, the bots' status polls, to its shard) after the single process (``baseline`` in the detail
line; ``--no-baseline`` skips it), each layout on a database of its own seeded alike. The
last line is then the sharded layout's.

With ``--json`` the last line is exactly ``{"sessions", "lateness_p99_ms_quiet",
"lateness_p99_ms_admin", "ratio", "admin_requests", "admin_errors"}``; the line before it,
``detail: {...}``, adds the pooled share of late ticks, the worst windows, the number of CSV
exports, the admin requests' times (the four slowest routes), the bots' errors and the load.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import tempfile
import threading
import time
import urllib.error
import urllib.request
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import create_engine
from sqlalchemy.orm import Session

from backend.bots import BotConfig, BotResult, rest, run_bots
from backend.protocol import Source
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.models import (
    VECTOR_DTYPE,
    Episode,
    PlaySession,
    Role,
    SampleRecord,
    SessionState,
    User,
    UserKind,
)
from bench.session_ramp import SERVER_ENV, migrate, serve, serve_sharded, spread_statuses

HISTORY_USER = "history"
SEED_BATCH = 5000
WINDOW_S = 3.0  # the sessions' status covers their last 90 ticks
LATENESS_BUDGET_MS = 5.0
SUMMARY_KEYS = (
    "sessions",
    "lateness_p99_ms_quiet",
    "lateness_p99_ms_admin",
    "ratio",
    "admin_requests",
    "admin_errors",
)
"""The keys of the ``--json`` last line, in order (the line before, ``detail:``, has all)."""
ADMIN = (SERVER_ENV["RGAME_ADMIN_USERNAME"], SERVER_ENV["RGAME_ADMIN_PASSWORD"])


def seed_history(url: str, rows: int, *, username: str = HISTORY_USER, seed: int = 0,
                 episode_ticks: int = 900) -> str:  # fmt: skip
    """Add an ended AIBO session of ``rows`` logged ticks (episodes of ``episode_ticks``,
    random vectors, a demonstrator answering most frames, some late) owned by a new
    registered user ``username`` to the migrated database at ``url``; its public id."""
    rng = np.random.default_rng(seed)
    engine = create_engine(url)
    n_in, n_out = len(AIBO_PERCEPTION), len(AIBO_ACTUATION)
    try:
        with Session(engine) as db, db.begin():
            user = User(username=username, kind=UserKind.REGISTERED, role=Role.DEMONSTRATOR)
            db.add(user)
            db.flush()
            row = PlaySession(
                user_id=user.id, platform="aibo", task="ugs", demonstrator="human",
                learner_kind="sogp", learner_params={}, tau=0.1, learn_from_default=False,
                seed=seed, state=SessionState.ENDED, ended_at=datetime.now(UTC),
            )  # fmt: skip
            db.add(row)
            db.flush()
            episodes = [
                Episode(
                    session_id=row.id,
                    number=number,
                    start_tick=start,
                    end_tick=min(rows, start + episode_ticks) - 1,
                    success=bool(number % 2),
                )
                for number, start in enumerate(range(0, rows, episode_ticks))
            ]
            db.add_all(episodes)
            db.flush()
            sid, public_id, ep_ids = row.id, row.public_id, [e.id for e in episodes]
        table = SampleRecord.__table__
        t0 = time.time() - rows / 30
        with engine.begin() as conn:
            for lo in range(0, rows, SEED_BATCH):
                m = min(rows, lo + SEED_BATCH) - lo
                perc = rng.uniform(-1, 1, (m, n_in)).astype(VECTOR_DTYPE)
                demo = rng.uniform(-1, 1, (m, n_out)).astype(VECTOR_DTYPE)
                learner = rng.uniform(-1, 1, (m, n_out)).astype(VECTOR_DTYPE)
                answered = rng.random(m) < 0.8
                lag = rng.choice([0, 0, 0, 1, 2], m)
                batch = []
                for i in range(m):
                    t, a = lo + i, bool(answered[i])
                    batch.append(
                        {
                            "session_id": sid,
                            "episode_id": ep_ids[t // episode_ticks],
                            "tick": t,
                            "frame_answered": t - int(lag[i]) if a else None,
                            "nominal_time": t / 30,
                            "wall_time": t0 + t / 30,
                            "perception": perc[i].tobytes(),
                            "demonstrator_action": demo[i].tobytes() if a else None,
                            "learner_action": learner[i].tobytes(),
                            "learner_confidence": 0.5,
                            "source": Source.DEMONSTRATOR if a else Source.LEARNER,
                            "confidence": 0.5,
                            "intervention": False,
                            "applied_action": (demo[i] if a else learner[i]).tobytes(),
                            "demonstration_requested": a,
                            "learned": a,
                            "sim_state": None,
                            "sim_version": "seed",
                        }
                    )
                conn.execute(table.insert(), batch)
    finally:
        engine.dispose()
    return public_id


def _call(base: str, method: str, path: str, token: str | None, body: Any = None) -> int:
    """One request, its body read to the end (a streamed export too); the status code."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method)
    if data is not None:
        req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            while r.read(1 << 16):
                pass
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


class AdminClient:
    """One admin looping over the dashboard's routes in a thread until stopped."""

    def __init__(self, base: str, history_id: str, sessions: list[str]) -> None:
        self.base = base
        self.history_id = history_id
        self.sessions = sessions
        self.requests = 0
        self.errors = 0
        self.csv_exports = 0
        self.failed: list[str] = []
        self.seconds: list[float] = []
        self.by_route: dict[str, list[float]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        creds = {"username": ADMIN[0], "password": ADMIN[1]}
        self.token = json.loads(self._post("/api/auth/login", creds))["access_token"]

    def _post(self, path: str, body: Any) -> bytes:
        req = urllib.request.Request(
            self.base + path, data=json.dumps(body).encode(), method="POST"
        )
        req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.read()

    def _get(self, path: str) -> Any:
        req = urllib.request.Request(self.base + path)
        req.add_header("Authorization", f"Bearer {self.token}")
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def routes(self) -> list[str]:
        """The paths of one round: every dashboard route, the CSV export last."""
        users = "/api/admin/users?limit=1000"
        user_ids = [u["id"] for u in self._get(users)]
        policy_ids = [p["id"] for p in self._get("/api/policies")]
        paths = [
            "/api/admin/stats",
            users,
            "/api/admin/sessions?limit=50",
            "/api/admin/demonstrators?limit=50",
            "/api/admin/evaluations",
            "/api/leaderboard?task=score&limit=50",
            "/api/policies",
            "/api/users",
            *(f"/api/policies/{p}" for p in policy_ids),
            *(f"/api/admin/users/{u}/lag" for u in user_ids),
            f"/api/sessions/{self.history_id}/lag",
        ]
        # the dashboard's watch view of each live session: status, lag, learner
        # internals and history in one request (from the API process when sharded)
        paths += [f"/api/admin/sessions/{sid}/live" for sid in self.sessions]
        paths.append(f"/api/sessions/{self.history_id}/samples.csv")
        return paths

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="admin-load", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop after the request under way (joins the thread)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def _run(self) -> None:
        paths = self.routes()
        while not self._stop.is_set():
            for path in paths:
                if self._stop.is_set():
                    return
                t = time.monotonic()
                try:
                    code = _call(self.base, "GET", path, self.token)
                except OSError as exc:
                    code, path = 0, f"{path} ({type(exc).__name__})"
                took = time.monotonic() - t
                self.seconds.append(took)
                self.by_route.setdefault(_route(path), []).append(took)
                self.requests += 1
                self.csv_exports += path.endswith(".csv") and code == 200
                if code != 200:
                    self.errors += 1
                    self.failed.append(f"{code} {path}")


def _route(path: str) -> str:
    """``path`` with its ids as placeholders (the route it hits), query dropped."""
    parts = path.split("?")[0].split("/")
    return "/".join("{id}" if p.isdigit() or len(p) >= 16 else p for p in parts)


async def _statuses(
    base: str, bots: list[BotResult], spread_s: float = 0.0
) -> list[dict[str, Any]]:
    """The ticking sessions' lateness, the requests spread over ``spread_s``."""
    found = await spread_statuses(base, bots, spread_s)
    return [s["tick_lateness_ms"] for s in found if s and s["tick_lateness_ms"]["n"]]


async def _windows(base: str, bots: list[BotResult], n: int) -> list[dict[str, Any]]:
    """Wait one window (discarded: it straddles the phase change), then poll ``n``."""
    out: list[dict[str, Any]] = []
    t = time.monotonic() + WINDOW_S
    for _ in range(n):
        t += WINDOW_S
        await asyncio.sleep(max(0.0, t - time.monotonic()))
        out += await _statuses(base, bots, WINDOW_S / 2)
    return out


def _phase(windows: list[dict[str, Any]]) -> dict[str, Any]:
    ticks = sum(w["n"] for w in windows)
    over = sum(w["over_budget"] for w in windows)
    p99 = [w["p99"] for w in windows]
    return {
        "lateness_p99_ms": round(float(np.mean(p99)), 3) if p99 else None,
        "lateness_p99_ms_worst": max(p99, default=None),
        "ticks_over_5ms_pct": round(100 * over / ticks, 3) if ticks else None,
        "windows": len(windows),
    }


async def run(
    base: str, history_id: str, sessions: int, rounds: int, windows: int, seed: int = 0
) -> dict[str, Any]:
    """The bots, then ``rounds`` of a quiet and an admin phase (module docstring)."""
    phase_s = (windows + 1) * WINDOW_S
    total = 10 + rounds * 2 * (phase_s + 30)  # the bots outlast the run; cancelled at its end
    cfg = BotConfig(url=base, controller="ugs", seconds=total, learner="sogp", seed=seed)
    bots: list[BotResult] = []
    task = asyncio.create_task(run_bots(cfg, sessions, results=bots))
    deadline = time.monotonic() + 60
    while len(await _statuses(base, bots)) < sessions or len(bots) < sessions:
        if time.monotonic() > deadline or task.done():
            raise RuntimeError("the bots' sessions did not all start ticking")
        await asyncio.sleep(0.5)
    admin = await asyncio.to_thread(
        AdminClient, base, history_id, [b.session_id for b in bots if b.session_id]
    )
    quiet: list[dict[str, Any]] = []
    loaded: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for _ in range(rounds):
        quiet += await _windows(base, bots, windows)
        admin.start()
        loaded += await _windows(base, bots, windows)
        await asyncio.to_thread(admin.stop)
    elapsed = time.monotonic() - t0
    bot_errors = sum(sum(b.errors.values()) for b in bots)
    for b in bots:  # end the sessions, so the server's drain has nothing to save
        if b.session_id and b.token:
            await rest(f"{base}/api/sessions/{b.session_id}/end", "POST", token=b.token)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    q, a = _phase(quiet), _phase(loaded)
    ratio = (
        round(a["lateness_p99_ms"] / q["lateness_p99_ms"], 3)
        if a["lateness_p99_ms"] and q["lateness_p99_ms"]
        else None
    )
    secs = np.array(admin.seconds) * 1000
    return {
        "sessions": sessions,
        "lateness_p99_ms_quiet": q["lateness_p99_ms"],
        "lateness_p99_ms_admin": a["lateness_p99_ms"],
        "ratio": ratio,
        "admin_requests": admin.requests,
        "admin_errors": admin.errors,
        "ticks_over_5ms_pct_quiet": q["ticks_over_5ms_pct"],
        "ticks_over_5ms_pct_admin": a["ticks_over_5ms_pct"],
        "lateness_p99_ms_worst_quiet": q["lateness_p99_ms_worst"],
        "lateness_p99_ms_worst_admin": a["lateness_p99_ms_worst"],
        "windows_quiet": q["windows"],
        "windows_admin": a["windows"],
        "csv_exports": admin.csv_exports,
        "admin_request_ms_p50": round(float(np.percentile(secs, 50)), 1) if secs.size else None,
        "admin_request_ms_max": round(float(secs.max()), 1) if secs.size else None,
        "admin_slowest_ms": {
            route: round(1000 * float(np.mean(ts)), 1)
            for route, ts in sorted(admin.by_route.items(), key=lambda kv: -np.mean(kv[1]))[:4]
        },
        "admin_failed": admin.failed[:10],
        "bot_errors": bot_errors,
        "seconds": round(elapsed, 1),
        "load_1min": round(os.getloadavg()[0], 2),
    }


def _layout(tmp: Path, shards: int, args: argparse.Namespace) -> dict[str, Any]:
    """One layout's run on a database of its own (``shards`` 0: the single process)."""
    url = migrate(f"sqlite:///{tmp / f'service-{shards}.db'}")
    t = time.monotonic()
    history = seed_history(url, args.history_rows)
    print(f"seeded {args.history_rows} ticks in {time.monotonic() - t:.1f} s", flush=True)
    name = "one process" if not shards else f"{shards} session shards + API process + nginx"
    print(f"layout: {name}", flush=True)
    server_cm = serve_sharded(tmp, shards, url) if shards else serve(tmp, url)
    with server_cm as server:
        out = asyncio.run(run(server.base, history, args.sessions, args.rounds, args.windows))
    out["history_rows"] = args.history_rows
    out["shards"] = shards
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3, help="quiet + admin phases")
    ap.add_argument("--windows", type=int, default=3, help="3-s windows measured per phase")
    ap.add_argument("--history-rows", type=int, default=100_000)
    ap.add_argument("--shards", type=int, default=0, help="run the sharded layout (N shards)")
    ap.add_argument(
        "--no-baseline", action="store_true", help="with --shards: skip the single process"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not 0 <= args.shards <= 16:
        ap.error("--shards must be within [0, 16]")
    with tempfile.TemporaryDirectory(prefix="rgame-admin-load-") as d:
        tmp = Path(d)
        baseline = None
        if args.shards and not args.no_baseline:
            baseline = _layout(tmp, 0, args)
            _show(baseline)
        out = _layout(tmp, args.shards, args)
    if baseline is not None:
        out["baseline"] = baseline
    _show(out)
    if args.json:
        print("detail: " + json.dumps(out))
        last = {k: out[k] for k in SUMMARY_KEYS}
        if baseline is not None:  # --shards: the same keys of the single process beside
            last["baseline"] = {k: baseline[k] for k in SUMMARY_KEYS}
        print(json.dumps(last))


def _show(out: dict[str, Any]) -> None:
    for k, v in out.items():
        if k != "baseline":
            print(f"{k:32s} {v}", flush=True)


if __name__ == "__main__":
    main()
