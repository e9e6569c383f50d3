"""Parquet and LeRobotDataset v3 exports of a session taught over the websocket: every
tick once, vectors intact, the LeRobot layout (info, stats, tasks, episodes, data) consistent
with the log."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from service_client import (
    client,
    guest,
    hello,
    is_type,
    new_session,
    recv_until,
    sqlite_url,
)

__all__ = ["client", "sqlite_url"]  # fixtures


def _play(client: TestClient, tok: str, sid: str) -> dict[int, list[float]]:
    """Two episodes of the virtual platform answered with y = -x; returns perceptions."""
    seen: dict[int, list[float]] = {}
    with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, is_type("welcome"))
        for i in range(24):
            f = recv_until(ws, is_type("frame"))
            seen[f.frame] = f.perception
            msg = {"type": "action", "frame": f.frame, "action": [-f.perception[0]]}
            ws.send_text(json.dumps(msg))
            if i == 10:
                ws.send_text(json.dumps({"type": "episode_end", "success": True}))
    client.post(f"/api/sessions/{sid}/end", headers={"Authorization": f"Bearer {tok}"})
    return seen


def test_parquet_export_holds_every_tick(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    seen = _play(client, tok, sid)
    r = client.get(f"/api/sessions/{sid}/samples.parquet", headers=h)
    assert r.status_code == 200
    t = pq.read_table(io.BytesIO(r.content))
    ticks = t.column("tick").to_pylist()
    assert ticks == list(range(len(ticks))) and len(ticks) >= max(seen)
    perc = np.array(t.column("perception").to_pylist())
    assert perc.shape == (len(ticks), 1)
    for tick, p in seen.items():
        if tick < len(ticks):
            assert perc[tick, 0] == pytest.approx(p[0], abs=1e-6)
    demo = t.column("demonstrator_action").to_pylist()
    answered = t.column("frame_answered").to_pylist()
    for d, f in zip(demo, answered, strict=True):
        assert (d is None) == (f is None)
        if d is not None:
            assert d[0] == pytest.approx(-seen[f][0], abs=1e-6)
    assert set(t.column("episode").to_pylist()) == {0, 1}
    assert json.loads(t.schema.metadata[b"rgame.actuation_names"]) == ["y"]
    _, other = guest(client)
    assert client.get(f"/api/sessions/{sid}/samples.parquet", headers=other).status_code == 404


def test_lerobot_v3_layout(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    _play(client, tok, sid)
    r = client.get(f"/api/sessions/{sid}/lerobot.zip", headers=h)
    assert r.status_code == 200
    z = zipfile.ZipFile(io.BytesIO(r.content))
    names = set(z.namelist())
    assert {
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
    } <= names
    info = json.loads(z.read("meta/info.json"))
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert info["features"]["observation.state"]["shape"] == [1]
    assert info["features"]["action"]["names"] == ["y"]
    data = pq.read_table(io.BytesIO(z.read("data/chunk-000/file-000.parquet")))
    eps = pq.read_table(io.BytesIO(z.read("meta/episodes/chunk-000/file-000.parquet")))
    assert info["total_frames"] == data.num_rows and info["total_episodes"] == eps.num_rows == 2
    assert sum(eps.column("length").to_pylist()) == data.num_rows
    idx = data.column("index").to_pylist()
    assert idx == list(range(data.num_rows))
    ep_idx = np.array(data.column("episode_index").to_pylist())
    frame_idx = np.array(data.column("frame_index").to_pylist())
    for row in eps.to_pylist():
        a, b = row["dataset_from_index"], row["dataset_to_index"]
        assert np.all(ep_idx[a:b] == row["episode_index"])
        assert frame_idx[a:b].tolist() == list(range(b - a))
    ts = np.array(data.column("timestamp").to_pylist())
    np.testing.assert_allclose(ts, frame_idx / 30, atol=1e-6)
    # action = applied action, state = perception, as logged
    logged = pq.read_table(
        io.BytesIO(client.get(f"/api/sessions/{sid}/samples.parquet", headers=h).content)
    )
    np.testing.assert_array_equal(
        np.array(data.column("action").to_pylist()),
        np.array(logged.column("applied_action").to_pylist()),
    )
    stats = json.loads(z.read("meta/stats.json"))
    state = np.array(data.column("observation.state").to_pylist())
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["max"], state.max(0), rtol=1e-6)
    tasks = pq.read_table(io.BytesIO(z.read("meta/tasks.parquet"))).to_pylist()
    assert tasks == [{"task_index": 0, "task": "virtual"}]
