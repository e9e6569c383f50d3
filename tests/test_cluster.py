"""The sharded service on one machine (``python -m backend.cluster``): two session shards,
an API-only process and the real nginx with ``deploy/nginx.conf``, on loopback, on SQLite
(WAL, several processes) and on PostgreSQL. New sessions land on both shards and each
session's requests and websocket reach its shard; the dashboard, accounts and exports reach
the API process; the API process refuses to host a live session with a sentence saying so;
the launcher stops every process together, on SIGTERM and when one of them dies. The
pieces without a server are in ``tests/test_roles.py``."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from service_client import ADMIN, TEST_SECRET, migrate, pg_server, sqlite_url
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.bots import BotConfig, run_bots
from backend.cluster import wait_ready
from backend.core.db import make_engine
from backend.local_server import free_port, stop_process
from backend.proxy import REPO_ROOT
from backend.storage.models import PlaySession

__all__ = ["pg_server", "sqlite_url"]  # fixtures

LIFETIME_S = 150  # the launcher (and with it every process) stops by itself
START_TIMEOUT_S = 90
ENV = {
    "SECRET_KEY": TEST_SECRET,
    "RGAME_ADMIN_USERNAME": ADMIN[0],
    "RGAME_ADMIN_PASSWORD": ADMIN[1],
    "RGAME_SESSIONS_PER_GUEST": "none",
}


def _call(
    base: str, path: str, method: str = "GET", body: Any = None, token: str | None = None
) -> tuple[int, Any]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a running (not zombie) process."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


@contextmanager
def launcher(
    url: str, run_dir: Path, shards: int = 2
) -> Iterator[tuple[subprocess.Popen[bytes], dict[str, Any], Path]]:
    """``python -m backend.cluster`` under ``timeout``; yields the process, its ready
    line's object and its output file. Killed at the end if still running."""
    out = run_dir.parent / f"{run_dir.name}.out"
    cmd = [
        "timeout", str(LIFETIME_S), sys.executable, "-m", "backend.cluster",
        "--shards", str(shards), "--port", str(free_port()), "--host", "127.0.0.1",
        "--database-url", url, "--run-dir", str(run_dir), "--stop-timeout", "20",
    ]  # fmt: skip
    with open(out, "w") as f:
        proc = subprocess.Popen(
            cmd, cwd=REPO_ROOT, env={**os.environ, **ENV}, stdout=f, stderr=subprocess.STDOUT
        )
    try:
        yield proc, wait_ready(out, proc, START_TIMEOUT_S), out
    finally:
        stop_process(proc, 40)


def _upstreams(access_log: str) -> list[tuple[str, str, str]]:
    """(method, path, upstream address) of every request nginx logged."""
    return [
        (m.group(1), m.group(2), m.group(3))
        for m in re.finditer(r'"(\w+) (\S+) HTTP/[\d.]+" \d+ .* up=(\S+)', access_log)
    ]


def _ports(run_dir: Path) -> dict[str, str]:
    """Each app process's loopback address, from the upstream file the launcher wrote."""
    conf = (run_dir / "nginx" / "nginx-replicas.conf").read_text()
    out = {}
    for name in ("s1", "s2", "api"):
        group = "rgame_admin" if name == "api" else f"rgame_{name}"
        block = re.search(rf"upstream {group} \{{(.*?)\}}", conf, re.S)
        assert block is not None
        out[name] = re.search(r"server (\S+) max_fails=1 fail_timeout=5s;", block.group(1))[1]
    return out


@pytest.mark.parametrize("database", ["sqlite", "postgres"])
def test_sessions_go_to_both_shards_and_the_dashboard_to_the_api_process(
    database: str, tmp_path: Path, request: pytest.FixtureRequest
):
    if database == "postgres":
        url = migrate(request.getfixturevalue("pg_server").create_database("rgame_cluster"))
    else:
        url = f"sqlite:///{tmp_path / 'rgame.db'}"  # the launcher migrates it
    run_dir = tmp_path / "run"
    with launcher(url, run_dir) as (proc, ready, _):
        base = ready["base"]
        addr = _ports(run_dir)
        name_of = {a: n for n, a in addr.items()}
        assert set(ready["processes"]) == {"s1", "s2", "api", "nginx"}
        # The API process takes only the cycles the shards leave (SCHED_IDLE), the shards
        # and nginx the normal policy.
        pids = ready["processes"]
        assert os.sched_getscheduler(pids["api"]) == os.SCHED_IDLE
        assert {os.sched_getscheduler(pids[n]) for n in ("s1", "s2", "nginx")} == {os.SCHED_OTHER}
        # ... at a raised priority (the tick path), which root may set: CI and this machine
        tick = {os.getpriority(os.PRIO_PROCESS, pids[n]) for n in ("s1", "s2", "nginx")}
        assert tick == ({-5} if os.geteuid() == 0 else {0}), tick

        # The API process never hosts a live session, with a sentence saying why.
        _, guest = _call(base, "/api/auth/guest", "POST", {})
        tok = guest["access_token"]
        direct = f"http://{addr['api']}"
        status, body = _call(direct, "/api/sessions", "POST", {"platform": "virtual"}, tok)
        assert status == 503 and body["code"] == "no_live_sessions", body
        assert "does not run live sessions" in body["detail"]
        assert _call(direct, "/api/health")[1]["role"] == "api"
        assert _call(f"http://{addr['s1']}", "/api/health")[1]["role"] == "sessions"

        # Bots play through the proxy: their sessions land on both shards, and tick.
        cfg = BotConfig(url=base, controller="identity", seconds=3.0, learner="sogp")
        summary = asyncio.run(run_bots(cfg, 4))
        assert summary.sessions == 4 and summary.errors == 0, summary.error_codes
        assert all(r.ticks > 0 for r in summary.results)
        sids = [r.session_id for r in summary.results]
        assert {s.split("-")[0] for s in sids} == {"s1", "s2"}, sids

        # The dashboard and accounts reach the API process; the proxy's health too.
        creds = {"username": ADMIN[0], "password": ADMIN[1]}
        _, login = _call(base, "/api/auth/login", "POST", creds)
        admin = login["access_token"]
        # a session is live on a shard: the API process counts it from the database
        created = _call(base, "/api/sessions", "POST", {"platform": "virtual"}, tok)[1]
        live_sid = created["id"]
        status, stats = _call(base, "/api/admin/stats", token=admin)
        assert status == 200 and stats["live_sessions"] == 1, stats
        assert _call(base, "/api/admin/sessions?limit=50", token=admin)[0] == 200
        # The dashboard's watch view of that session comes from the API process, out of
        # the snapshot its shard publishes once a second (ticking once resumed).
        assert _call(base, f"/api/sessions/{live_sid}/resume", "POST", {}, tok)[0] == 200
        deadline, view = time.monotonic() + 15, {}
        while time.monotonic() < deadline:
            status, view = _call(base, f"/api/admin/sessions/{live_sid}/live", token=admin)
            if status == 200 and view["status"]["ticks"] >= 30:
                break
            time.sleep(0.2)
        assert view.get("source") == "snapshot" and view["status"]["ticks"] >= 30, view
        assert view["learner"]["kind"] == created["learner_kind"], view
        assert view["history"]["entries"], view
        assert _call(base, "/api/leaderboard?task=score&limit=5", token=tok)[0] == 200
        assert _call(base, "/api/health")[1]["replica"] == "api"
        # A shard's session's export is made by the API process, from the database.
        req = urllib.request.Request(f"{base}/api/sessions/{sids[0]}/samples.csv")
        req.add_header("Authorization", f"Bearer {admin}")
        with urllib.request.urlopen(req, timeout=30) as r:
            csv_lines = r.read().decode().splitlines()
        assert len(csv_lines) > 1 and csv_lines[0].startswith(("session", "tick", "id"))
        # A session's own routes reach its shard (it answers with the live status).
        status, sess = _call(base, f"/api/sessions/{live_sid}", token=tok)
        assert status == 200 and sess["live"] is not None, sess
        _call(base, f"/api/sessions/{live_sid}/end", "POST", {}, tok)

        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=40) == 0
    log = (run_dir / "nginx.log").read_text()  # nginx writes its access log to stdout
    routes = _upstreams(log)
    for method, path, up in routes:
        target = name_of.get(up)
        sid = re.match(r"/(?:api|ws)/sessions/(s\d)-", path)
        if path.endswith("/samples.csv"):
            assert target == "api", (method, path, up)
        elif sid:
            assert target == sid.group(1), (method, path, up)
        elif path.startswith(("/api/admin/", "/api/auth/", "/api/leaderboard", "/api/health")):
            assert target == "api", (method, path, up)
        elif method == "POST" and path == "/api/sessions":
            assert target in ("s1", "s2"), (method, path, up)
    assert any(p.startswith("/api/admin/") for _, p, _ in routes)
    assert any(p.endswith("/samples.csv") for _, p, _ in routes)
    engine = make_engine(url)
    try:
        with Session(engine) as db:
            ids = db.scalars(select(PlaySession.public_id)).all()
        assert set(sids) <= set(ids) and live_sid in ids  # one database for every shard
    finally:
        engine.dispose()


def test_the_launcher_stops_every_process_together(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'rgame.db'}"
    # On SIGTERM: every process exits, the launcher with 0.
    with launcher(url, tmp_path / "run1", shards=2) as (proc, ready, out):
        pids = list(ready["processes"].values())
        assert all(_alive(p) for p in pids)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=40) == 0, out.read_text()
        assert time.monotonic() - t < 30
        assert not [p for p in pids if _alive(p)]
        assert "rgame cluster stopped" in out.read_text()
    # When one process dies, the launcher stops the others and exits non-zero.
    with launcher(url, tmp_path / "run2", shards=2) as (proc, ready, out):
        pids = ready["processes"]
        os.kill(pids["s2"], signal.SIGKILL)
        assert proc.wait(timeout=40) == 1, out.read_text()
        assert "s2 exited" in out.read_text()
        assert not [n for n, p in pids.items() if _alive(p)]
