"""Dataset exports in standard formats: Parquet (the whole per-tick log of a session) and
the LeRobotDataset v3 layout (so the data trains standard imitation-learning policies).

Parquet: one row per tick, ordered by tick; scalar columns as in the CSV export, vectors as
fixed-size float32 lists (``perception``, ``demonstrator_action`` (null when absent),
``learner_action``, ``applied_action``); the space's dimension names are in the schema
metadata (``rgame.perception_names``, ``rgame.actuation_names``).

LeRobot v3 (``codebase_version`` ``v3.0``)::

    meta/info.json                              fps, features (dtype, shape, names), paths
    meta/stats.json                             mean/std/min/max/count per numeric feature
    meta/tasks.parquet                          task_index, task (the index, as LeRobot reads it)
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

import io
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from sqlalchemy import Engine, Integer, LargeBinary, String, select, type_coerce

from backend.storage.models import VECTOR_DTYPE, Episode, SampleRecord

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000
ROW_GROUP_ROWS = 5_000
"""Ticks per Parquet row group and per database batch (≈ 1 MB of AIBO vectors): a 200 k
tick export peaked 12 MB above its start with these, 28 MB with 10 000."""


def _matrix(flat: np.ndarray, dim: int, mask: np.ndarray | None = None) -> pa.Array:
    """Fixed-size float32 list column of the rows of ``flat`` (``mask``: null rows)."""
    child = pa.array(np.ascontiguousarray(flat, dtype=np.float32).reshape(-1), type=pa.float32())
    if mask is None:
        return pa.FixedSizeListArray.from_arrays(child, dim)
    return pa.FixedSizeListArray.from_arrays(child, dim, mask=pa.array(mask))


def _schema_metadata(perception: Sequence[str], actuation: Sequence[str]) -> dict[bytes, bytes]:
    return {
        b"rgame.perception_names": json.dumps(list(perception)).encode(),
        b"rgame.actuation_names": json.dumps(list(actuation)).encode(),
    }


# The log's columns as the driver returns them: vectors as raw float32 bytes, the source as
# its string, flags as 0/1 (SQLite) or booleans (PostgreSQL). Skipping SQLAlchemy's
# per-value conversions (a NumPy array per vector, an enum member per row) makes a read
# about five times cheaper, and it all runs holding the GIL that the event loop needs.
_RAW_SCALARS = (
    SampleRecord.tick,
    SampleRecord.episode_id,
    SampleRecord.frame_answered,
    SampleRecord.nominal_time,
    SampleRecord.wall_time,
    type_coerce(SampleRecord.source, String),
    SampleRecord.confidence,
    SampleRecord.learner_confidence,
    type_coerce(SampleRecord.intervention, Integer),
    type_coerce(SampleRecord.demonstration_requested, Integer),
    type_coerce(SampleRecord.learned, Integer),
)
_RAW_VECTORS = tuple(
    type_coerce(c, LargeBinary)
    for c in (
        SampleRecord.perception,
        SampleRecord.demonstrator_action,
        SampleRecord.learner_action,
        SampleRecord.applied_action,
    )
)


def _matrix_of(blobs: Sequence[bytes | None], dim: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Rows of float32 vectors from their stored bytes (one join, one ``frombuffer``), and
    the mask of the missing ones (None when none is)."""
    missing = [b is None for b in blobs]
    if any(missing):
        zero = bytes(dim * VECTOR_DTYPE.itemsize)
        blobs = [zero if b is None else b for b in blobs]
    flat = np.frombuffer(b"".join(blobs), dtype=VECTOR_DTYPE)
    return flat.reshape(len(blobs), dim), (np.array(missing) if any(missing) else None)


@dataclass(frozen=True)
class LogBatch:
    """Consecutive ticks of a session's log as columns: the scalars (named as in
    :func:`log_schema`, flags as booleans) and the vectors as ``(rows, dim)`` float32
    matrices; ``demonstrator_missing`` marks the rows without a demonstrator action (their
    row of ``demonstrator_action`` is zeros), None when every row has one."""

    scalars: dict[str, pa.Array]
    perception: np.ndarray
    demonstrator_action: np.ndarray
    demonstrator_missing: np.ndarray | None
    learner_action: np.ndarray
    applied_action: np.ndarray

    @property
    def rows(self) -> int:
        return len(self.perception)


def _log_batch(rows: Sequence[Any], numbers: dict[int, int], n_in: int, n_out: int) -> LogBatch:
    (tick, episode_id, answered, nominal, wall, source, conf, lconf, interv, requested,
     learned, perc, demo, lact, applied) = zip(*rows, strict=True)  # fmt: skip
    ticks = pa.array(tick, pa.int64())
    answered_arr = pa.array(answered, pa.int64())
    demo_m, demo_missing = _matrix_of(demo, n_out)
    return LogBatch(
        scalars={
            "tick": ticks,
            "episode": pa.array([numbers.get(e) for e in episode_id], pa.int64()),
            "frame_answered": answered_arr,
            "lag": pc.subtract(ticks, answered_arr),
            "nominal_time": pa.array(nominal, pa.float64()),
            "wall_time": pa.array(wall, pa.float64()),
            "source": pa.array(source, pa.string()),
            "confidence": pa.array(conf, pa.float32()),
            "learner_confidence": pa.array(lconf, pa.float32()),
            "intervention": pa.array(np.array(interv, dtype=bool)),
            "demonstration_requested": pa.array(np.array(requested, dtype=bool)),
            "learned": pa.array(np.array(learned, dtype=bool)),
        },
        perception=_matrix_of(perc, n_in)[0],
        demonstrator_action=demo_m,
        demonstrator_missing=demo_missing,
        learner_action=_matrix_of(lact, n_out)[0],
        applied_action=_matrix_of(applied, n_out)[0],
    )


def iter_log_batches(
    engine: Engine, session_id: int, n_in: int, n_out: int, batch_rows: int = ROW_GROUP_ROWS
) -> Iterator[LogBatch]:
    """The per-tick log of one session, ordered by tick, in batches of at most
    ``batch_rows`` ticks read from the database as a stream (``yield_per``: a server-side
    cursor on PostgreSQL), so memory stays bounded by one batch."""
    # A Core connection, not an ORM session: rows come back as plain tuples, at about
    # half the cost of the ORM's rows.
    with engine.connect() as conn:
        numbers: dict[int, int] = {
            i: n
            for i, n in conn.execute(
                select(Episode.id, Episode.number).where(Episode.session_id == session_id)
            )
        }
        result = conn.execution_options(yield_per=batch_rows).execute(
            select(*_RAW_SCALARS, *_RAW_VECTORS)
            .where(SampleRecord.session_id == session_id)
            .order_by(SampleRecord.tick)
        )
        for rows in result.partitions():
            yield _log_batch(rows, numbers, n_in, n_out)


def iter_session_batches(
    engine: Engine,
    session_id: int,
    perception: Sequence[str],
    actuation: Sequence[str],
    batch_rows: int = ROW_GROUP_ROWS,
) -> Iterator[pa.RecordBatch]:
    """The per-tick log of one session (see module docstring) as Arrow record batches of
    at most ``batch_rows`` ticks (:func:`iter_log_batches`); one empty batch for a session
    without ticks."""
    n_in, n_out = len(perception), len(actuation)
    schema = log_schema(perception, actuation)
    empty = True
    for b in iter_log_batches(engine, session_id, n_in, n_out, batch_rows):
        empty = False
        arrays = [
            *b.scalars.values(),
            _matrix(b.perception, n_in),
            _matrix(b.demonstrator_action, n_out, b.demonstrator_missing),
            _matrix(b.learner_action, n_out),
            _matrix(b.applied_action, n_out),
        ]
        yield pa.RecordBatch.from_arrays(arrays, schema=schema)
    if empty:
        yield pa.RecordBatch.from_pylist([], schema=schema)


def log_schema(perception: Sequence[str], actuation: Sequence[str]) -> pa.Schema:
    """The Arrow schema of :func:`iter_session_batches` (and of the Parquet export)."""
    n_in, n_out = len(perception), len(actuation)
    fields = [
        ("tick", pa.int64()),
        ("episode", pa.int64()),
        ("frame_answered", pa.int64()),
        ("lag", pa.int64()),
        ("nominal_time", pa.float64()),
        ("wall_time", pa.float64()),
        ("source", pa.string()),
        ("confidence", pa.float32()),
        ("learner_confidence", pa.float32()),
        ("intervention", pa.bool_()),
        ("demonstration_requested", pa.bool_()),
        ("learned", pa.bool_()),
        ("perception", pa.list_(pa.float32(), n_in)),
        ("demonstrator_action", pa.list_(pa.float32(), n_out)),
        ("learner_action", pa.list_(pa.float32(), n_out)),
        ("applied_action", pa.list_(pa.float32(), n_out)),
    ]
    return pa.schema(fields, metadata=_schema_metadata(perception, actuation))


def session_table(
    engine: Engine, session_id: int, perception: Sequence[str], actuation: Sequence[str]
) -> pa.Table:
    """The per-tick log of one session as one Arrow table (in memory: for small sessions
    and tests; exports use :func:`iter_parquet`)."""
    return pa.Table.from_batches(
        list(iter_session_batches(engine, session_id, perception, actuation)),
        schema=log_schema(perception, actuation),
    )


class _Chunks(io.RawIOBase):
    """A write-only file that keeps what is written until :meth:`take` hands it on."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []
        self._pos = 0

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        self._parts.append(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def take(self) -> bytes:
        out, self._parts = b"".join(self._parts), []
        return out


def iter_parquet(
    engine: Engine,
    session_id: int,
    perception: Sequence[str],
    actuation: Sequence[str],
    row_group_rows: int = ROW_GROUP_ROWS,
) -> Iterator[bytes]:
    """The Parquet file of one session's log, as byte chunks: one row group of at most
    ``row_group_rows`` ticks per database batch, written as soon as it is read, so the
    whole export never sits in memory."""
    sink = _Chunks()
    schema = log_schema(perception, actuation)
    with pq.ParquetWriter(sink, schema) as writer:
        for batch in iter_session_batches(
            engine, session_id, perception, actuation, row_group_rows
        ):
            if batch.num_rows:
                writer.write_batch(batch, row_group_size=row_group_rows)
            if chunk := sink.take():
                yield chunk
    yield sink.take()


class RunningStats:
    """Mean, (population) standard deviation, min and max per column, merged chunk by
    chunk (Chan et al.'s pairwise update, as accurate as a two-pass computation). Rows with
    a NaN are no values (a study's collector not judged) and are left out."""

    def __init__(self, dim: int) -> None:
        self.n = 0
        self.mean = np.zeros(dim)
        self.m2 = np.zeros(dim)
        self.min = np.full(dim, np.inf)
        self.max = np.full(dim, -np.inf)

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        if not np.isfinite(x).all():
            x = x[np.isfinite(x).all(axis=1)]
        m = len(x)
        if m == 0:
            return
        mean = x.mean(0)
        m2 = ((x - mean) ** 2).sum(0)
        n = self.n + m
        delta = mean - self.mean
        self.mean = self.mean + delta * (m / n)
        self.m2 = self.m2 + m2 + delta**2 * (self.n * m / n)
        self.n = n
        self.min = np.minimum(self.min, x.min(0))
        self.max = np.maximum(self.max, x.max(0))

    def to_dict(self) -> dict[str, Any]:
        if self.n == 0:
            z = [0.0] * len(self.mean)
            return {"mean": z, "std": z, "min": z, "max": z, "count": [0]}
        return {
            "mean": self.mean.tolist(),
            "std": np.sqrt(self.m2 / self.n).tolist(),
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "count": [self.n],
        }


def tasks_table(task: str) -> pa.Table:
    """``meta/tasks.parquet`` as LeRobot reads it: a pandas frame whose index is the task
    (``meta.tasks.iloc[i].name`` is the task of ``task_index`` i), written without pandas as
    the two columns and the pandas metadata that names ``task`` the index."""
    meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "rgame"},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    schema = pa.schema(
        [("task_index", pa.int64()), ("task", pa.string())],
        metadata={b"pandas": json.dumps(meta).encode()},
    )
    return pa.table({"task_index": [0], "task": [task]}, schema=schema)


LEROBOT_SCHEMA_SCALARS = (
    ("timestamp", pa.float32()),
    ("frame_index", pa.int64()),
    ("episode_index", pa.int64()),
    ("index", pa.int64()),
    ("task_index", pa.int64()),
)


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
    batch_rows: int = ROW_GROUP_ROWS,
) -> dict[str, Any]:
    """Write one session as a LeRobotDataset v3 under ``root``; returns ``info.json``.

    The data file is written a row group per database batch of at most ``batch_rows``
    ticks, and the statistics are merged batch by batch, so memory stays bounded however
    long the session."""
    root = Path(root)
    n_in, n_out = len(perception), len(actuation)
    schema = pa.schema(
        [
            ("observation.state", pa.list_(pa.float32(), n_in)),
            ("action", pa.list_(pa.float32(), n_out)),
            *LEROBOT_SCHEMA_SCALARS,
        ]
    )
    names = ["observation.state", "action", *(n for n, _ in LEROBOT_SCHEMA_SCALARS)]
    stats = {n: RunningStats(n_in if n == "observation.state" else n_out if n == "action" else 1)
             for n in names}  # fmt: skip
    data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True, exist_ok=True)
    ep_rows: list[dict[str, Any]] = []
    total = 0
    with engine.connect() as conn, pq.ParquetWriter(data_file, schema) as writer:
        episodes = conn.execute(
            select(Episode.id, Episode.number, Episode.success)
            .where(Episode.session_id == session_id)
            .order_by(Episode.number)
        ).all()
        for ep_id, number, success in episodes:
            result = conn.execution_options(yield_per=batch_rows).execute(
                select(_RAW_VECTORS[0], _RAW_VECTORS[3])  # perception, applied action
                .where(SampleRecord.episode_id == ep_id)
                .order_by(SampleRecord.tick)
            )
            k, n = len(ep_rows), 0
            for rows in result.partitions():
                m = len(rows)
                state = _matrix_of([p for p, _ in rows], n_in)[0]
                action = _matrix_of([a for _, a in rows], n_out)[0]
                frames = np.arange(n, n + m, dtype=np.int64)
                cols = {
                    "observation.state": state,
                    "action": action,
                    "timestamp": (frames / fps).astype(np.float32),
                    "frame_index": frames,
                    "episode_index": np.full(m, k, dtype=np.int64),
                    "index": np.arange(total + n, total + n + m, dtype=np.int64),
                    "task_index": np.zeros(m, dtype=np.int64),
                }
                for name, x in cols.items():
                    stats[name].add(x)
                arrays = [
                    _matrix(state, n_in),
                    _matrix(action, n_out),
                    *(pa.array(cols[c], t) for c, t in LEROBOT_SCHEMA_SCALARS),
                ]
                writer.write_batch(
                    pa.RecordBatch.from_arrays(arrays, schema=schema), row_group_size=batch_rows
                )
                n += m
            if n == 0:
                continue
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
                    "rgame/episode_number": number,
                    "rgame/success": success,
                }
            )
            total += n
    ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(ep_rows) if ep_rows else pa.table({}), ep_file)
    pq.write_table(tasks_table(task), root / "meta" / "tasks.parquet")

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
    stats_out = {name: st.to_dict() for name, st in stats.items()}
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "stats.json").write_text(json.dumps(stats_out, indent=2))
    return info
