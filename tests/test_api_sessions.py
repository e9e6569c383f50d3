"""Session, policy, sample-export and lag routes: creation and validation, ownership
(another user's is 404), policies saved from a live session and used to start another,
streamed CSV."""

from __future__ import annotations

import csv
import io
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


def _teach(client: TestClient, tok: str, sid: str, n: int, f=lambda x: 0.8 * x) -> list:
    """Demonstrate y = f(x) for n frames over the websocket; returns the frames seen."""
    seen = []
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        for _ in range(n):
            fr = recv_until(ws, is_type("frame"))
            seen.append(fr)
            y = f(fr.perception[0])
            ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [y]}))
        recv_until(ws, lambda m: m.type == "frame" and m.frame > seen[-1].frame + 1)
    return seen


def test_create_list_get_and_ownership(client: TestClient):
    _, h = guest(client)
    _, other = guest(client)
    sid = new_session(client, h, learner_params={"w": 0.3, "capacity": 50})
    got = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert got["state"] == "created" and got["learner_kind"] == "sogp"
    assert got["learner_params"] == {"w": 0.3, "capacity": 50}
    assert got["websocket"] == f"/ws/sessions/{sid}"
    sid2 = new_session(client, h, platform="aibo", task="goalie", start=None)
    mine = [s["id"] for s in client.get("/api/sessions", headers=h).json()]
    assert mine == [sid2, sid]
    assert client.get("/api/sessions", headers=other).json() == []
    for method, path in [
        ("get", f"/api/sessions/{sid}"),
        ("post", f"/api/sessions/{sid}/pause"),
        ("post", f"/api/sessions/{sid}/end"),
        ("get", f"/api/sessions/{sid}/lag"),
        ("get", f"/api/sessions/{sid}/samples.csv"),
        ("get", f"/api/sessions/{sid}/learner"),
    ]:
        assert getattr(client, method)(path, headers=other).status_code == 404, path
    assert client.get("/api/sessions/nope", headers=h).status_code == 404
    assert client.get(f"/api/sessions/{sid}").status_code == 401
    # admins see every session
    ids = {s["id"] for s in client.get("/api/admin/sessions", headers=admin_headers(client)).json()}
    assert {sid, sid2} <= ids


@pytest.mark.parametrize(
    "body",
    [
        {"platform": "mars"},
        {"platform": "aibo", "task": "dance"},
        {"platform": "virtual", "learner_kind": "perceptron"},
        {"platform": "virtual", "learner_params": {"w": -1}},
        {"platform": "virtual", "learner_params": {"no_such_param": 1}},
        {"platform": "virtual", "start": 2},
        {"platform": "aibo", "task": "ugs", "start": 999},
        {"platform": "aibo", "task": "ugs", "start": 0},  # start locations are 1..13
        {"platform": "aibo", "task": "goalie", "start": 14},
        {"platform": "virtual", "tau": 1.5},
        {"platform": "virtual", "demonstrator": "hgc"},
        {"platform": "virtual", "unknown": 1},
        # learners a guest could make arbitrarily expensive at 30 Hz
        {"platform": "virtual", "learner_kind": "roger", "learner_params": {"particles": 10**6}},
        {"platform": "virtual", "learner_kind": "roger", "learner_params": {"max_experts": None}},
        {"platform": "virtual", "learner_kind": "sogp", "learner_params": {"capacity": 10**9}},
    ],
)
def test_bad_session_specs_are_422_and_create_nothing(client: TestClient, body: dict):
    _, h = guest(client)
    r = client.post("/api/sessions", json=body, headers=h)
    assert r.status_code == 422, (body, r.text)
    if "learner_params" in body and body.get("learner_kind") in ("roger", "sogp"):
        assert "in a live session" in r.text
    assert client.get("/api/sessions", headers=h).json() == []


def test_learner_size_caps_allow_the_thesis_settings(client: TestClient):
    _, h = guest(client)
    params = {"particles": 10, "capacity": 300, "max_experts": 100}
    r = client.post(
        "/api/sessions",
        json={"platform": "virtual", "learner_kind": "roger", "learner_params": params},
        headers=h,
    )
    assert r.status_code == 201, r.text


def test_policy_save_inspect_start_from_and_delete(client: TestClient):
    tok, h = guest(client)
    _, other = guest(client)
    sid = new_session(client, h)
    _teach(client, tok, sid, 25)
    internals = client.get(f"/api/sessions/{sid}/learner", headers=h).json()
    assert internals["kind"] == "sogp" and internals["points_seen"] >= 20
    r = client.post("/api/policies", json={"session_id": sid, "name": "slope"}, headers=h)
    assert r.status_code == 201, r.text
    pol = r.json()
    assert pol["kind"] == "sogp" and pol["points_seen"] >= 20 and pol["session_id"] == sid
    assert [p["id"] for p in client.get("/api/policies", headers=h).json()] == [pol["id"]]
    assert client.get("/api/policies", headers=other).json() == []
    assert client.get(f"/api/policies/{pol['id']}", headers=other).status_code == 404
    detail = client.get(f"/api/policies/{pol['id']}", headers=h).json()
    assert detail["internals"]["points_seen"] == pol["points_seen"]
    # a new session started from the policy: its learner is confident at once
    r = client.post(
        "/api/sessions", json={"platform": "virtual", "policy_id": pol["id"]}, headers=other
    )
    assert r.status_code == 404
    sid2 = new_session(client, h, policy_id=pol["id"])
    assert (
        client.get(f"/api/sessions/{sid2}/learner", headers=h).json()["points_seen"]
        == (pol["points_seen"])
    )
    with client.websocket_connect(f"/ws/sessions/{sid2}") as ws:
        ws.send_text(hello(tok))
        f = recv_until(ws, lambda m: m.type == "frame" and m.frame >= 3)
        assert f.source.value == "learner" and f.learner_confidence > 0.1
    child = client.post("/api/policies", json={"session_id": sid2}, headers=h).json()
    assert child["parent_id"] == pol["id"]  # lineage
    assert client.delete(f"/api/policies/{pol['id']}", headers=other).status_code == 404
    assert client.delete(f"/api/policies/{pol['id']}", headers=h).status_code == 204
    assert client.get(f"/api/policies/{pol['id']}", headers=h).status_code == 404
    ended = client.post(f"/api/sessions/{sid}/end", headers=h)
    assert ended.status_code == 200
    assert client.post("/api/policies", json={"session_id": sid}, headers=h).status_code == 409


def test_csv_export_streams_every_tick(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    seen = _teach(client, tok, sid, 15, f=lambda x: -x)
    client.post(f"/api/sessions/{sid}/end", headers=h)
    r = client.get(f"/api/sessions/{sid}/samples.csv", headers=h)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert [int(x["tick"]) for x in rows] == list(range(len(rows)))
    assert len(rows) >= len(seen)
    by_tick = {int(x["tick"]): x for x in rows}
    for fr in seen:
        row = by_tick[fr.frame]
        assert float(row["perception.x"]) == pytest.approx(fr.perception[0], abs=1e-6)
        if row["frame_answered"]:
            answered = next(s for s in seen if s.frame == int(row["frame_answered"]))
            assert float(row["demonstrator_action.y"]) == pytest.approx(
                -answered.perception[0], abs=1e-5
            )
            assert int(row["lag"]) == fr.frame - answered.frame
    assert {x["source"] for x in rows} <= {"demonstrator", "learner", "default"}


def test_lag_per_session_and_per_user(client: TestClient):
    tok, h = guest(client)
    a = new_session(client, h)
    b = new_session(client, h)
    _teach(client, tok, a, 12)
    _teach(client, tok, b, 12)
    la = client.get(f"/api/sessions/{a}/lag", headers=h).json()
    assert la["stored"]["n"] >= 10 and la["live"]["n"] == la["stored"]["n"]
    lb = client.get(f"/api/sessions/{b}/lag", headers=h).json()["stored"]
    me = client.get("/api/users/me/lag", headers=h).json()
    assert me["sessions"] == 2 and me["n"] == la["stored"]["n"] + lb["n"]
    assert me["p50"] <= me["p95"] <= me["p99"] <= me["max"]
    uid = client.get("/api/users/me", headers=h).json()["id"]
    assert client.get(f"/api/admin/users/{uid}/lag", headers=h).status_code == 403
    ah = admin_headers(client)
    assert client.get(f"/api/admin/users/{uid}/lag", headers=ah).json()["n"] == me["n"]
