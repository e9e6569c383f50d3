"""Process roles without a server: an API-only process's registry refuses to host a live
session and leaves nothing half-made; an account's session limit counts its live sessions
on the other shards; a study participant is pinned to the shard of their trials by the
replica cookie; the compose upstream file of the sharded profile is the rendered one.
The layout itself, with real processes and nginx: ``tests/test_cluster.py``."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import pytest
from service_client import migrate, open_client, sqlite_url
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.proxy import COMPOSE_API, COMPOSE_SHARDS, REPO_ROOT, replicas_conf
from backend.sessions.factory import SessionSpec
from backend.sessions.registry import NoLiveSessionsError, SessionLimitError, SessionRegistry
from backend.storage.models import PlaySession, Role, SessionState, User, UserKind
from backend.storage.writer import SampleWriter

__all__ = ["sqlite_url"]  # fixture


def test_an_api_process_refuses_to_host_a_live_session(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'rgame.db'}")
    engine = make_engine(url)

    async def try_create() -> None:
        reg = SessionRegistry(
            engine, SampleWriter(engine), replica_id="api", switch_interval=None,
            hosts_sessions=False,
        )  # fmt: skip
        await reg.start()
        try:
            spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=1)
            with pytest.raises(NoLiveSessionsError, match="does not run live sessions"):
                await reg.create(spec, None)
            assert len(reg) == 0
        finally:
            await reg.shutdown()

    asyncio.run(try_create())
    with Session(engine) as db:  # nothing half-created
        assert db.scalar(select(func.count()).select_from(PlaySession)) == 0
    engine.dispose()


def test_the_sharded_compose_upstreams_are_rendered_from_its_services():
    committed = (REPO_ROOT / "deploy" / "nginx-sharded.conf").read_text()
    assert committed == replicas_conf(COMPOSE_SHARDS, api=COMPOSE_API)
    compose = (REPO_ROOT / "docker-compose.yml").read_text()
    for (rid, addr), role in [*((s, "sessions") for s in COMPOSE_SHARDS), (COMPOSE_API[0], "api")]:
        service = addr.split(":")[0]
        block = re.search(rf"\n  {service}:\n(.*?)(?=\n  \S|\Z)", compose, re.S)
        assert block is not None, service
        assert f"RGAME_REPLICA_ID: {rid}" in block.group(0), service
        assert f"RGAME_ROLE: {role}" in block.group(0), service
    assert "nginx-sharded.conf:/etc/nginx/rgame/nginx-replicas.conf" in compose
    # every REST group exists in both layouts' files, so deploy/nginx.conf resolves
    for conf in (committed, (REPO_ROOT / "deploy" / "nginx-replicas.conf").read_text()):
        for group in ("rgame_any", "rgame_rest", "rgame_admin"):
            assert f"upstream {group} {{" in conf


def test_a_participants_requests_are_pinned_to_the_shard_of_their_trials(sqlite_url: str):
    """Behind the proxy a participant's requests follow the ``rgame_replica`` cookie: the
    shard that answers their first request names itself, so their trials (live sessions
    of that shard) and every later request meet in one process."""
    from test_studies_api import Participant, new_study, researcher

    c = open_client(sqlite_url, replica_id="s2", role="sessions")
    try:
        study = new_study(c, researcher(c))
        p = Participant(c, study["slug"])
        r = c.post(f"/api/participate/{p.slug}", json={"params": {}, "device": "keyboard"})
        assert r.status_code == 200, r.text
        assert re.search(r"rgame_replica=s2\b", r.headers["set-cookie"])
    finally:
        c.__exit__(None, None, None)


def test_an_accounts_session_limit_counts_its_sessions_on_other_shards(tmp_path: Path):
    """A guest (one live session) holding a session on shard s1 is refused one on s2 —
    from the database, where s1's rows say the session is live — and may start one there
    once it has ended."""
    url = migrate(f"sqlite:///{tmp_path / 'rgame.db'}")
    engine = make_engine(url)
    with Session(engine) as db:
        user = User(username="g-shards", kind=UserKind.GUEST, role=Role.DEMONSTRATOR)
        db.add(user)
        db.flush()
        uid = user.id
        other = PlaySession(
            public_id="s1-" + "a" * 29, user_id=uid, platform="virtual", learner_kind="sogp",
            state=SessionState.RUNNING,
        )  # fmt: skip
        db.add(other)
        db.commit()
        other_id = other.id
    spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp", seed=1)

    async def on_s2() -> tuple[bool, str | None]:
        reg = SessionRegistry(
            engine, SampleWriter(engine), replica_id="s2", switch_interval=None,
            sessions_per_account={"guest": 1},
        )  # fmt: skip
        await reg.start()
        try:
            refused = False
            try:
                await reg.create(spec, uid, account="guest")
            except SessionLimitError as exc:
                refused = "already have a live session" in exc.detail
            assert len(reg) == 0
            with Session(engine) as db:  # s1's session ends
                db.get(PlaySession, other_id).state = SessionState.ENDED
                db.commit()
            live = await reg.create(spec, uid, account="guest")
            return refused, live.public_id
        finally:
            await reg.shutdown()

    refused, created = asyncio.run(on_s2())
    engine.dispose()
    assert refused and created is not None and created.startswith("s2-")
