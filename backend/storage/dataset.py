"""Dataset exports in standard formats: Parquet (the whole per-tick log of a session) and
the LeRobotDataset v3 layout (so the data trains standard imitation-learning policies).

Parquet: one row per tick, ordered by tick; scalar columns as in the CSV export, vectors as
fixed-size float32 lists (``perception``, ``demonstrator_action`` (null when absent),
``learner_action``, ``applied_action``); the space's dimension names are in the schema
metadata (``rgame.perception_names``, ``rgame.actuation_names``).

LeRobot v3 (``codebase_version`` ``v3.0``)::

    meta/info.json                              fps, features (dtype, shape, names), paths
    meta/stats.json                             mean/std/min/max/count per numeric feature
    meta/tasks.parquet                          task_index, task
    meta/episodes/chunk-000/file-000.parquet    per episode: length, tasks, row range, file
    data/chunk-000/file-000.parquet             observation.state, action, timestamp,
                                                frame_index, episode_index, index, task_index

``observation.state`` is the perception, ``action`` the applied action (what the robot did,
whoever chose it). Episodes are the session's logged episodes that have ticks, in order,
re-indexed from 0; ``frame_index`` counts within the episode and ``timestamp`` is
``frame_index / fps``. Everything goes into one data file (a session is far below the
100 MB file size LeRobot splits at).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from backend.storage.models import VECTOR_DTYPE, Episode, SampleRecord

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000


def _vectors(values: list[np.ndarray | None], dim: int) -> pa.Array:
    """Fixed-size float32 list column; None rows become nulls."""
    flat = np.zeros((len(values), dim), dtype=np.float32)
    mask = np.zeros(len(values), dtype=bool)
    for i, v in enumerate(values):
        if v is None:
            mask[i] = True
        else:
            flat[i] = v
    child = pa.array(flat.reshape(-1), type=pa.float32())
    arr = pa.FixedSizeListArray.from_arrays(child, dim)
    if mask.any():
        arr = pa.FixedSizeListArray.from_arrays(child, dim, mask=pa.array(mask))
    return arr


def session_table(
    engine: Engine, session_id: int, perception: Sequence[str], actuation: Sequence[str]
) -> pa.Table:
    """The per-tick log of one session as an Arrow table (see module docstring)."""
    with Session(engine) as db:
        numbers = {
            i: n
            for i, n in db.execute(
                select(Episode.id, Episode.number).where(Episode.session_id == session_id)
            )
        }
        rows = db.scalars(
            select(SampleRecord)
            .where(SampleRecord.session_id == session_id)
            .order_by(SampleRecord.tick)
        ).all()
    cols: dict[str, Any] = {
        "tick": pa.array([r.tick for r in rows], pa.int64()),
        "episode": pa.array([numbers.get(r.episode_id) for r in rows], pa.int64()),
        "frame_answered": pa.array([r.frame_answered for r in rows], pa.int64()),
        "lag": pa.array(
            [None if r.frame_answered is None else r.tick - r.frame_answered for r in rows],
            pa.int64(),
        ),
        "nominal_time": pa.array([r.nominal_time for r in rows], pa.float64()),
        "wall_time": pa.array([r.wall_time for r in rows], pa.float64()),
        "source": pa.array([r.source.value for r in rows], pa.string()),
        "confidence": pa.array([r.confidence for r in rows], pa.float32()),
        "learner_confidence": pa.array([r.learner_confidence for r in rows], pa.float32()),
        "intervention": pa.array([r.intervention for r in rows], pa.bool_()),
        "demonstration_requested": pa.array([r.demonstration_requested for r in rows], pa.bool_()),
        "learned": pa.array([r.learned for r in rows], pa.bool_()),
        "perception": _vectors([r.perception for r in rows], len(perception)),
        "demonstrator_action": _vectors([r.demonstrator_action for r in rows], len(actuation)),
        "learner_action": _vectors([r.learner_action for r in rows], len(actuation)),
        "applied_action": _vectors([r.applied_action for r in rows], len(actuation)),
    }
    meta = {
        b"rgame.perception_names": json.dumps(list(perception)).encode(),
        b"rgame.actuation_names": json.dumps(list(actuation)).encode(),
    }
    return pa.table(cols).replace_schema_metadata(meta)


def _stats(x: np.ndarray) -> dict[str, Any]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if len(x) == 0:
        z = [0.0] * x.shape[1]
        return {"mean": z, "std": z, "min": z, "max": z, "count": [0]}
    return {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "count": [len(x)],
    }


def write_lerobot(
    engine: Engine,
    session_id: int,
    root: str | Path,
    *,
    perception: Sequence[str],
    actuation: Sequence[str],
    fps: int,
    task: str,
    robot_type: str,
) -> dict[str, Any]:
    """Write one session as a LeRobotDataset v3 under ``root``; returns ``info.json``."""
    root = Path(root)
    with Session(engine) as db:
        episodes = db.scalars(
            select(Episode).where(Episode.session_id == session_id).order_by(Episode.number)
        ).all()
        rows = db.execute(
            select(SampleRecord.episode_id, SampleRecord.perception, SampleRecord.applied_action)
            .where(SampleRecord.session_id == session_id)
            .order_by(SampleRecord.tick)
        ).all()
    by_episode: dict[int | None, list[tuple[np.ndarray, np.ndarray]]] = {}
    for ep_id, p, a in rows:
        by_episode.setdefault(ep_id, []).append((p, a))
    n_in, n_out = len(perception), len(actuation)
    state_parts, action_parts, ep_index, frame_index = [], [], [], []
    ep_rows: list[dict[str, Any]] = []
    total = 0
    for ep in episodes:
        ticks = by_episode.get(ep.id)
        if not ticks:
            continue
        k = len(ep_rows)
        n = len(ticks)
        state_parts.append(np.array([p for p, _ in ticks], dtype=VECTOR_DTYPE).reshape(n, n_in))
        action_parts.append(np.array([a for _, a in ticks], dtype=VECTOR_DTYPE).reshape(n, n_out))
        ep_index.append(np.full(n, k, dtype=np.int64))
        frame_index.append(np.arange(n, dtype=np.int64))
        ep_rows.append(
            {
                "episode_index": k,
                "tasks": [task],
                "length": n,
                "data/chunk_index": 0,
                "data/file_index": 0,
                "dataset_from_index": total,
                "dataset_to_index": total + n,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "rgame/episode_number": ep.number,
                "rgame/success": ep.success,
            }
        )
        total += n
    state = np.concatenate(state_parts) if state_parts else np.zeros((0, n_in), np.float32)
    action = np.concatenate(action_parts) if action_parts else np.zeros((0, n_out), np.float32)
    frames = np.concatenate(frame_index) if frame_index else np.zeros(0, np.int64)
    episode = np.concatenate(ep_index) if ep_index else np.zeros(0, np.int64)
    timestamp = (frames / fps).astype(np.float32)
    data = pa.table(
        {
            "observation.state": _vectors(list(state), n_in),
            "action": _vectors(list(action), n_out),
            "timestamp": pa.array(timestamp, pa.float32()),
            "frame_index": pa.array(frames, pa.int64()),
            "episode_index": pa.array(episode, pa.int64()),
            "index": pa.array(np.arange(total, dtype=np.int64), pa.int64()),
            "task_index": pa.array(np.zeros(total, dtype=np.int64), pa.int64()),
        }
    )
    data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(data, data_file)
    ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(ep_rows) if ep_rows else pa.table({}), ep_file)
    pq.write_table(
        pa.table({"task_index": pa.array([0], pa.int64()), "task": pa.array([task])}),
        root / "meta" / "tasks.parquet",
    )

    def feature(dtype: str, shape: list[int], names: Any) -> dict[str, Any]:
        return {"dtype": dtype, "shape": shape, "names": names}

    features = {
        "observation.state": feature("float32", [n_in], list(perception)),
        "action": feature("float32", [n_out], list(actuation)),
        "timestamp": feature("float32", [1], None),
        "frame_index": feature("int64", [1], None),
        "episode_index": feature("int64", [1], None),
        "index": feature("int64", [1], None),
        "task_index": feature("int64", [1], None),
    }
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(ep_rows),
        "total_frames": total,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": fps,
        "splits": {"train": f"0:{len(ep_rows)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
    }
    stats = {
        "observation.state": _stats(state),
        "action": _stats(action),
        "timestamp": _stats(timestamp),
        "frame_index": _stats(frames),
        "episode_index": _stats(episode),
        "index": _stats(np.arange(total)),
        "task_index": _stats(np.zeros(total)),
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
    return info
