"""The admin demonstrators view's data-based reliability: three demonstrators of the virtual
platform over the websocket, two showing y = sin(πx), one answering at random."""

from __future__ import annotations

import json
import math

import numpy as np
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

FRAMES = 45


def _demonstrate(client: TestClient, answer, n: int = FRAMES) -> int:
    tok, h = guest(client)
    sid = new_session(client, h)
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        last = 0
        for _ in range(n):
            fr = recv_until(ws, is_type("frame"))
            a = float(np.clip(answer(fr.perception[0]), -1, 1))
            ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [a]}))
            last = fr.frame
        recv_until(ws, lambda m: m.type == "frame" and m.frame > last + 2)
    assert client.get(f"/api/sessions/{sid}/lag", headers=h).status_code == 200  # flush
    return client.get("/api/users/me", headers=h).json()["id"]


def test_the_random_demonstrator_gets_the_lowest_data_reliability(client: TestClient):
    rng = np.random.default_rng(0)
    good = [_demonstrate(client, lambda x: math.sin(math.pi * x)) for _ in range(2)]
    bad = _demonstrate(client, lambda _x: rng.uniform(-1, 1))
    lazy = _demonstrate(client, lambda x: x, n=5)  # too few frames to be judged
    rows = {
        r["user_id"]: r
        for r in client.get("/api/admin/demonstrators", headers=admin_headers(client)).json()
    }
    judged = {u: rows[u]["demonstration_reliability"] for u in (*good, bad)}
    for u, est in judged.items():
        assert est is not None and est["task"] == "virtual", (u, est)
        assert est["samples"] >= 30
    assert judged[bad]["value"] < 0.5 <= min(judged[u]["value"] for u in good)
    assert judged[bad]["noise_var"] > 5 * max(judged[u]["noise_var"] for u in good)
    assert rows[lazy]["demonstration_reliability"] is None
    # the link figure is still there, and separate
    assert rows[bad]["reliability"] is not None
