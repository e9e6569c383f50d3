"""Admin demonstrators view: per user, samples, demonstrated ticks, lag and reliability
from the log; admin-only."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from service_client import (
    admin_headers,
    client,
    guest,
    hello,
    is_type,
    new_session,
    recv_until,
    sqlite_url,
)

__all__ = ["client", "sqlite_url"]  # fixtures


def _demonstrate(client: TestClient, tok: str, sid: str, n: int) -> None:
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        last = None
        for _ in range(n):
            fr = recv_until(ws, is_type("frame"))
            ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [0.5]}))
            last = fr.frame
        recv_until(ws, lambda m: m.type == "frame" and m.frame > last + 2)


def test_demonstrators_counts_lag_and_reliability(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    _demonstrate(client, tok, sid, 15)
    _, idle_h = guest(client)
    new_session(client, idle_h)  # a user with a session but no demonstration
    assert client.get(f"/api/sessions/{sid}/lag", headers=h).status_code == 200  # flush
    adm = admin_headers(client)
    rows = client.get("/api/admin/demonstrators", headers=adm).json()
    me = next(
        r for r in rows if r["user_id"] == client.get("/api/users/me", headers=h).json()["id"]
    )
    assert me["sessions"] == 1
    assert me["demonstrated"] >= 15 and me["samples"] >= me["demonstrated"]
    assert me["lag"]["n"] >= 15
    assert me["reliability"] == pytest.approx(1 - me["lag"]["late"] / me["lag"]["n"])
    assert 0.0 <= me["reliability"] <= 1.0
    idle = [r for r in rows if r["demonstrated"] == 0 and r["role"] != "admin"]
    assert idle and all(r["reliability"] is None for r in idle)
    assert rows.index(me) < rows.index(idle[0])  # most demonstrated first
    assert client.get("/api/admin/demonstrators", headers=h).status_code == 403
