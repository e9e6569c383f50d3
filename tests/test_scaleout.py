"""Scale-out: two app replicas on one PostgreSQL behind the real nginx with
``deploy/nginx.conf``. Bots play several sessions through the proxy; every session's
websocket and REST calls reach the replica that created it (nginx's own access log says
where each request went), no bot sees an error, every tick is stored once; the cookie
routes requests that name no session; a stopped replica's sessions are answered by a live
one from the database. Plus the pieces without a server: replica ids in session ids, a
replica ending only its own stale sessions, the compose upstream file."""

from __future__ import annotations

import asyncio
import json
import re
import urllib.error
import urllib.request
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError
from service_client import TEST_SECRET, migrate, pg_server, sqlite_url
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session
from websockets.sync.client import connect as ws_connect

from backend.bots import BotConfig, run_bots, ws_url
from backend.core.config import Settings
from backend.core.db import make_engine
from backend.local_server import local_server
from backend.protocol import PROTOCOL_VERSION
from backend.sessions.registry import SessionRegistry
from backend.storage.models import PlaySession, SampleRecord, SessionState, new_public_id
from backend.storage.writer import SampleWriter
from bench.nginx_proxy import COMPOSE_REPLICAS, REPO, nginx_proxy, replicas_conf

__all__ = ["pg_server", "sqlite_url"]  # fixtures

LIFETIME_S = 150  # servers and proxy stop by themselves even if the test is killed
N_BOTS = 6


def _call(
    base: str, path: str, method: str = "GET", body: Any = None, token: str | None = None,
    cookie: str | None = None,
) -> tuple[int, Any, dict[str, str]]:  # fmt: skip
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(base + path, data=data, method=method)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    if cookie:
        req.add_header("Cookie", cookie)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read() or b"null"), dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null"), dict(e.headers)


def _routes(access_log: str) -> list[tuple[str, str, str]]:
    """(method, path, upstream address) of every request nginx logged."""
    out = []
    for m in re.finditer(r'"(\w+) (\S+) HTTP/[\d.]+" \d+ .* up=(\S+)', access_log):
        out.append((m.group(1), m.group(2), m.group(3)))
    return out


def test_sessions_reach_their_replica_through_nginx(pg_server, tmp_path: Path):
    url = migrate(pg_server.create_database("rgame_scaleout"))
    env = {"SECRET_KEY": TEST_SECRET, "RGAME_LEARNER_KIND": "sogp"}
    with ExitStack() as all_servers:
        stacks = {rid: all_servers.enter_context(ExitStack()) for rid in ("r1", "r2")}
        servers = {
            rid: stacks[rid].enter_context(
                local_server(
                    url,
                    tmp_path / f"{rid}.log",
                    env={**env, "RGAME_REPLICA_ID": rid},
                    lifetime_s=LIFETIME_S,
                )
            )
            for rid in ("r1", "r2")
        }
        addr = {rid: s.base.removeprefix("http://") for rid, s in servers.items()}
        replica_of = {a: rid for rid, a in addr.items()}
        proxy = all_servers.enter_context(
            nginx_proxy(list(addr.items()), tmp_path / "nginx", lifetime_s=LIFETIME_S)
        )
        for server in servers.values():  # warm up: the first session imports the learners
            _, login, _ = _call(server.base, "/api/auth/guest", "POST", {})
            _, first, _ = _call(
                server.base, "/api/sessions", "POST", {"platform": "virtual"}, login["access_token"]
            )
            _call(
                server.base, f"/api/sessions/{first['id']}/end", "POST", {}, login["access_token"]
            )
        # Requests that name no session are balanced over both replicas.
        answered = {_call(proxy.base, "/api/health")[1]["replica"] for _ in range(6)}
        assert answered == {"r1", "r2"}

        cfg = BotConfig(
            url=proxy.base, controller="identity", seconds=5.0, learner="sogp", record=True
        )
        summary = asyncio.run(run_bots(cfg, N_BOTS))
        assert summary.sessions == N_BOTS and summary.errors == 0, summary.error_codes
        sids = [r.session_id for r in summary.results]
        # No error means every bot's hello got a welcome: its session's replica answered
        # (another replica refuses with session_ended).
        assert all(r.ticks > 0 for r in summary.results), [r.ticks for r in summary.results]
        assert {s.split("-")[0] for s in sids} == {"r1", "r2"}  # both replicas got sessions

        # The cookie set at creation routes a request that names no session in its URL
        # (saving a policy: the session is in the body) to the session's replica.
        _, login, _ = _call(proxy.base, "/api/auth/guest", "POST", {})
        tok = login["access_token"]
        status, sess, headers = _call(
            proxy.base, "/api/sessions", "POST", {"platform": "virtual"}, tok
        )
        assert status == 201, sess
        rid = sess["id"].split("-")[0]
        assert re.search(rf"rgame_replica={rid}\b", headers["set-cookie"])
        other = "r2" if rid == "r1" else "r1"
        save = {"session_id": sess["id"], "name": "via-cookie"}
        status, out, _ = _call(
            proxy.base, "/api/policies", "POST", save, tok, f"rgame_replica={other}"
        )
        assert status == 409, out  # the other replica does not hold the live session
        status, out, _ = _call(
            proxy.base, "/api/policies", "POST", save, tok, f"rgame_replica={rid}"
        )
        assert status == 201, out

        # A stopped replica's sessions: REST and websocket reach the live one (backup),
        # which answers from the shared database instead of a proxy error.
        gone = sids[[s.split("-")[0] for s in sids].index("r1")]
        gone_token = summary.results[sids.index(gone)].token
        stacks["r1"].close()  # SIGTERM: a graceful drain
        status, out, _ = _call(proxy.base, f"/api/sessions/{gone}", token=gone_token)
        assert status == 200 and out["state"] == "ended" and out["live"] is None
        with ws_connect(ws_url(proxy.base, f"/ws/sessions/{gone}"), open_timeout=10) as ws:
            hello = {"type": "hello", "version": PROTOCOL_VERSION, "token": gone_token}
            ws.send(json.dumps(hello))
            reply = json.loads(ws.recv(timeout=10))
        assert reply["type"] == "error" and reply["code"] == "session_ended", reply
        assert _call(proxy.base, "/api/health")[1]["replica"] == "r2"
    log = proxy.log.read_text()

    # nginx's log: every request about a bot's session went to the session's replica.
    routes = _routes(log)
    for sid in sids:
        mine = [(m, p, replica_of.get(up)) for m, p, up in routes if sid in p]
        kinds = {(m, p.split("?")[0].removeprefix(f"/api/sessions/{sid}")) for m, p, _ in mine}
        assert ("GET", f"/ws/sessions/{sid}") in kinds and ("POST", "/end") in kinds, mine
        if sid != gone:
            assert {r for _, _, r in mine} == {sid.split("-")[0]}, mine

    engine = create_engine(url)
    try:
        with Session(engine) as db:
            for sid in sids:
                row = db.scalar(select(PlaySession).where(PlaySession.public_id == sid))
                assert row is not None and row.state is SessionState.ENDED
                ticks = db.scalars(
                    select(SampleRecord.tick)
                    .where(SampleRecord.session_id == row.id)
                    .order_by(SampleRecord.tick)
                ).all()
                # exactly once: contiguous from 0, and every frame the bot was sent is stored
                seen = summary.results[sids.index(sid)].perceptions
                assert ticks == list(range(len(ticks))) and max(seen) <= len(ticks)
            n = db.scalar(select(func.count()).select_from(PlaySession))
            assert n == N_BOTS + 3  # + the warm-up and cookie sessions
    finally:
        engine.dispose()


def test_session_ids_carry_the_replica():
    plain = new_public_id()
    assert len(plain) == 32 and "-" not in plain
    for rid in ("r1", "a", "abcdefgh"):
        pid = new_public_id(rid)
        assert len(pid) == 32 and pid.startswith(f"{rid}-")
        assert re.fullmatch(r"[0-9a-f]+", pid[len(rid) + 1 :])
    assert Settings(replica_id="r7").replica_id == "r7"
    for bad in ("R1", "r-1", "toolongid", "r 1"):
        with pytest.raises(ValidationError):
            Settings(replica_id=bad)


def test_a_replica_ends_only_its_own_stale_sessions(sqlite_url: str):
    engine = make_engine(sqlite_url)
    ids = {"r1-stale": None, "r2-live": None, "r10-other": None}
    with Session(engine) as db:
        for pid in ids:
            row = PlaySession(
                public_id=pid, platform="virtual", learner_kind="sogp", state=SessionState.RUNNING
            )
            db.add(row)
            db.flush()
            ids[pid] = row.id
        db.commit()

    async def start_r1() -> str:
        reg = SessionRegistry(engine, SampleWriter(engine), replica_id="r1", switch_interval=None)
        await reg.start()
        try:
            from backend.sessions.factory import SessionSpec

            spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=1)
            return (await reg.create(spec, None)).public_id
        finally:
            await reg.shutdown()

    new = asyncio.run(start_r1())
    assert new.startswith("r1-") and len(new) == 32
    with Session(engine) as db:
        states = {pid: db.get(PlaySession, i).state for pid, i in ids.items()}
    engine.dispose()
    assert states == {
        "r1-stale": SessionState.ENDED,  # left by an earlier r1 process
        "r2-live": SessionState.RUNNING,  # another replica's: untouched
        "r10-other": SessionState.RUNNING,  # "r1" is not a prefix of replica "r10"
    }


def test_compose_upstreams_are_rendered_from_the_compose_replicas():
    committed = (REPO / "deploy" / "nginx-replicas.conf").read_text()
    assert committed == replicas_conf(COMPOSE_REPLICAS)
    compose = (REPO / "docker-compose.yml").read_text()
    for rid, addr in COMPOSE_REPLICAS:
        service = addr.split(":")[0]
        block = re.search(rf"\n  {service}:\n(.*?)(?=\n  \S|\Z)", compose, re.S)
        assert block is not None, service
        assert f"RGAME_REPLICA_ID: {rid}" in block.group(0), service
    for bad in ([], [("r1", "a:1"), ("r1", "b:1")], [("R1", "a:1")], [("r-1", "a:1")]):
        with pytest.raises(ValueError):
            replicas_conf(bad)
