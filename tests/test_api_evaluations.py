"""Admin field evaluations of a saved policy: started in the background, progress polled
to completion, the per-location table read back; admin-only; bad requests refused."""

from __future__ import annotations

from fastapi.testclient import TestClient
from service_client import admin_headers, client, guest, new_session, sqlite_url

__all__ = ["client", "sqlite_url"]  # fixtures


def _policy(client: TestClient, headers: dict[str, str]) -> int:
    sid = new_session(client, headers, platform="aibo", task="ugs")
    r = client.post("/api/policies", json={"session_id": sid, "name": "fresh"}, headers=headers)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _wait(client: TestClient, job_id: int, headers: dict[str, str]) -> dict:
    """The job over REST once it has finished (the runner says when, bounded)."""
    job = client.get(f"/api/admin/evaluations/{job_id}", headers=headers).json()
    assert 0 <= job["done"] <= job["total"]  # progress while it runs
    client.app.state.evaluations.wait(job_id, 60)
    job = client.get(f"/api/admin/evaluations/{job_id}", headers=headers).json()
    assert 0 <= job["done"] <= job["total"]
    return job


def test_evaluation_runs_to_completion_and_is_deterministic(client: TestClient):
    _, h = guest(client)
    pid = _policy(client, h)
    adm = admin_headers(client)
    body = {"policy_id": pid, "locations": [1, 5], "trials_per_location": 2, "max_ticks": 20}
    results = []
    for _ in range(2):
        r = client.post("/api/admin/evaluations", json=body, headers=adm)
        assert r.status_code == 202, r.text
        assert r.json()["task"] == "score" and r.json()["total"] == 4
        job = _wait(client, r.json()["id"], adm)
        assert job["state"] == "done", job["error"]
        assert job["done"] == job["total"] == 4 and job["progress"] == 1.0
        results.append(job["result"])
    res = results[0]
    assert [row["location"] for row in res["per_location"]] == [1, 5]
    assert all(row["trials"] == 2 for row in res["per_location"])
    # an untrained policy does not score within 20 ticks: every trial times out
    assert res["successes"] == 0 and {t["outcome"] for t in res["trials"]} == {"timeout"}
    assert all(t["ticks"] == 20 for t in res["trials"])
    assert results[1]["trials"] == res["trials"]  # same seed, same trials
    listed = client.get("/api/admin/evaluations", headers=adm).json()
    assert len(listed) == 2 and listed[0]["id"] > listed[1]["id"]


def test_evaluations_are_admin_only_and_bad_requests_are_refused(client: TestClient):
    _, h = guest(client)
    pid = _policy(client, h)
    adm = admin_headers(client)
    assert (
        client.post("/api/admin/evaluations", json={"policy_id": pid}, headers=h).status_code == 403
    )
    assert client.get("/api/admin/evaluations", headers=h).status_code == 403
    bad = [
        ({"policy_id": 10**6}, 404),
        ({"policy_id": pid, "task": "dance"}, 422),
        ({"policy_id": pid, "locations": [0]}, 422),
        ({"policy_id": pid, "locations": [14]}, 422),
        ({"policy_id": pid, "trials_per_location": 0}, 422),
        ({"policy_id": pid, "max_ticks": 10**6}, 422),
    ]
    for body, code in bad:
        r = client.post("/api/admin/evaluations", json=body, headers=adm)
        assert r.status_code == code, (body, r.text)
    assert client.get("/api/admin/evaluations", headers=adm).json() == []
    assert client.get("/api/admin/evaluations/99", headers=adm).status_code == 404
