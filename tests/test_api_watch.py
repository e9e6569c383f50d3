"""Admin watch of a saved policy: stepped episode with the perception and the true-world
render; deterministic given the seed; admin-only; bad requests refused."""

from __future__ import annotations

import base64

from fastapi.testclient import TestClient
from service_client import admin_headers, client, guest, new_session, sqlite_url

__all__ = ["client", "sqlite_url"]  # fixtures


def _policy(client: TestClient, headers: dict[str, str]) -> int:
    sid = new_session(client, headers, platform="aibo", task="ugs")
    r = client.post("/api/policies", json={"session_id": sid}, headers=headers)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_watch_steps_an_episode_with_perception_and_world_render(client: TestClient):
    _, h = guest(client)
    pid = _policy(client, h)
    adm = admin_headers(client)
    views = []
    for _ in range(2):
        r = client.post("/api/admin/watch", json={"policy_id": pid, "location": 3}, headers=adm)
        assert r.status_code == 201, r.text
        w = r.json()
        assert w["tick"] == 0 and w["task"] == "score" and len(w["perception"]) == 24
        r = client.post(f"/api/admin/watch/{w['id']}/step", json={"ticks": 5}, headers=adm)
        assert r.status_code == 200, r.text
        views.append(r.json())
    v = views[0]
    assert v["tick"] == 5 and len(v["action"]) == 10
    png = base64.b64decode(v["world_png"].split(",", 1)[1])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert views[1]["perception"] == v["perception"]  # same seed, same episode
    assert views[1]["id"] != v["id"]


def test_watch_is_admin_only_and_bad_requests_are_refused(client: TestClient):
    _, h = guest(client)
    pid = _policy(client, h)
    adm = admin_headers(client)
    assert client.post("/api/admin/watch", json={"policy_id": pid}, headers=h).status_code == 403
    for body, code in [
        ({"policy_id": 10**6}, 404),
        ({"policy_id": pid, "location": 14}, 422),
        ({"policy_id": pid, "task": "dance"}, 422),
    ]:
        assert client.post("/api/admin/watch", json=body, headers=adm).status_code == code
    assert client.post("/api/admin/watch/99/step", json={}, headers=adm).status_code == 404
    w = client.post("/api/admin/watch", json={"policy_id": pid}, headers=adm).json()
    bad = client.post(f"/api/admin/watch/{w['id']}/step", json={"ticks": 31}, headers=adm)
    assert bad.status_code == 422
    r = client.post(f"/api/admin/watch/{w['id']}/step", json={"ticks": 1}, headers=adm)
    assert r.json()["tick"] == 1  # the refused step changed nothing
