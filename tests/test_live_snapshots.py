"""Live snapshots: a session process (``RGAME_ROLE=sessions``) publishes its live sessions'
figures once a second, and an API-only process on the same database answers the
dashboard's watch view (``GET /api/admin/sessions/{id}/live``) from them, without reaching
the session's process; the session's own process answers it from memory. A single process
publishes nothing."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

from service_client import (
    admin_headers,
    guest,
    hello,
    is_type,
    new_session,
    open_client,
    sqlite_url,
)
from service_client import recv_until as recv
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.storage.models import LearnerHistoryEntry, LiveSnapshot, PlaySession

__all__ = ["sqlite_url"]  # fixture

WAIT_S = 10.0  # the publisher writes about once a second


def _until(fn: Callable[[], Any], what: str) -> Any:
    """Poll ``fn`` (another process's once-a-second write) until it returns a truthy value."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        out = fn()
        if out:
            return out
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_the_api_process_serves_a_shards_session_from_its_snapshot(sqlite_url: str):
    shard = open_client(sqlite_url, replica_id="s1", role="sessions")
    api = open_client(sqlite_url, replica_id="api", role="api")
    engine = make_engine(sqlite_url)
    try:
        token, headers = guest(shard)
        sid = new_session(shard, headers)
        admin_api, admin_shard = admin_headers(api), admin_headers(shard)
        url = f"/api/admin/sessions/{sid}/live"
        assert api.get(url, headers=admin_api).status_code == 409  # nothing published yet

        with shard.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(token))
            recv(ws, is_type("welcome"))
            for seq in range(1, 100):  # > 3 s of ticks: three publications at least
                f = recv(ws, is_type("frame"))
                ws.send_text(
                    json.dumps({"type": "action", "frame": f.frame, "action": [0.3], "seq": seq})
                )

            def published() -> dict[str, Any] | None:
                r = api.get(url, headers=admin_api)
                body = r.json() if r.status_code == 200 else None
                return body if body and body["history"]["entries"][-1]["tick"] >= 60 else None

            view = _until(published, "the shard's snapshot")
            assert view["source"] == "snapshot" and 0 <= view["age_seconds"] < WAIT_S
            st = view["status"]
            assert st["state"] == "running" and st["ticks"] >= 60 and st["clients"] == 1
            assert st["tick_lateness_ms"]["n"] > 0 and st["frame_rtt_ms"]["n"] > 0
            assert view["learner"]["kind"] == "sogp" and view["learner"]["points_seen"] > 0
            ticks = [e["tick"] for e in view["history"]["entries"]]
            assert len(ticks) >= 2 and ticks == sorted(set(ticks))
            assert view["lag"]["live"]["n"] > 0
            assert view["lag"]["stored"]["n"] > 0  # from the logged ticks (the shard's writer)
            # The dashboard's session list shows it live too, from the same snapshot.
            listed = api.get("/api/admin/sessions?limit=50", headers=admin_api).json()
            row = next(r for r in listed if r["id"] == sid)
            assert row["live"] is not None and row["live"]["ticks"] >= 60, row
            limited = api.get(url + "?history=1", headers=admin_api).json()
            assert len(limited["history"]["entries"]) == 1

            # The session's own process answers from memory, the same figures and more.
            local = shard.get(url, headers=admin_shard).json()
            assert local["source"] == "process" and local["age_seconds"] == 0
            assert local["status"]["ticks"] >= st["ticks"]
            assert len(local["history"]["entries"]) >= len(ticks)

            # Only admins; an unknown id is 404.
            assert api.get(url, headers=guest(api)[1]).status_code == 403
            assert api.get("/api/admin/sessions/s1-nope/live", headers=admin_api).status_code == 404

        assert shard.post(f"/api/sessions/{sid}/end", headers=headers).status_code == 200
        assert api.get(url, headers=admin_api).status_code == 409
        with Session(engine) as db:
            row_id = db.scalar(select(PlaySession.id).where(PlaySession.public_id == sid))

            def snapshot_gone() -> bool:
                db.expire_all()
                return db.get(LiveSnapshot, row_id) is None

            _until(snapshot_gone, "the ended session's snapshot to go")
            kept = db.scalar(select(func.count()).where(LearnerHistoryEntry.session_id == row_id))
            assert kept and kept >= len(ticks)  # the history stays
    finally:
        api.__exit__(None, None, None)
        shard.__exit__(None, None, None)
        engine.dispose()


def test_a_single_process_publishes_nothing(sqlite_url: str):
    c = open_client(sqlite_url)
    engine = make_engine(sqlite_url)
    try:
        assert c.app.state.registry.publisher is None
        token, headers = guest(c)
        sid = new_session(c, headers)
        with c.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(token))
            recv(ws, is_type("welcome"))
            for _ in range(40):
                recv(ws, is_type("frame"))
            view = c.get(f"/api/admin/sessions/{sid}/live", headers=admin_headers(c)).json()
            assert view["source"] == "process" and view["status"]["ticks"] >= 30
        with Session(engine) as db:
            row_id = db.scalar(select(PlaySession.id).where(PlaySession.public_id == sid))
            assert db.get(LiveSnapshot, row_id) is None
            assert not db.scalar(
                select(func.count()).where(LearnerHistoryEntry.session_id == row_id)
            )
    finally:
        c.__exit__(None, None, None)
        engine.dispose()
