"""A whole study as one flat table of frames: one Parquet file or one CSV file, streamed.

The rows are the LeRobot export's frames (:mod:`backend.studies.dataset`: the same
episodes in the same order, the same per-frame columns and values, the same anonymised
collector index; excluded participants left out unless asked for), each with the episode's
facts beside it, so one file answers "who did what in which trial" without a join:

=============================  =========  ==================================================
column                         type       what it is
=============================  =========  ==================================================
``rgame/session``              string     the trial's session (its public id)
``rgame/participant_index``    int64      the participant, 0, 1, … in order of arrival (the
                                          same number as ``complementary_info.collector_id``)
``rgame/participant_id``       int64      the participants CSV's ``participant``
``rgame/condition``            string     the participant's condition
``rgame/trial_index``          int64      the trial (0: the practice)
``rgame/practice``             bool       the practice trial
``rgame/start_location``       int64      1-based; empty for the scorer's kick-off
``rgame/episode_number``       int64      the episode in its session
``rgame/success``              bool       the trial's outcome
=============================  =========  ==================================================

then every per-frame column of the LeRobot export (``observation.state``, ``action``,
``next.reward``, ``next.done``, ``complementary_info.*``, ``timestamp``, ``frame_index``,
``episode_index``, ``index``, ``task_index``).

Parquet keeps the vectors as fixed-size lists (as LeRobot does), written a row group per
database batch. CSV has no lists: each vector is one column per dimension, named after it
(``observation.state.black_x`` … ``action.kick``, ``complementary_info.policy_action.kick``),
written a batch at a time by Arrow's streaming CSV writer. Either way the memory is one
database batch of at most ``batch_rows`` ticks, however large the study.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from backend.storage.models import PlaySession
from backend.studies.dataset import BATCH_ROWS, EpisodeRef, Progress, study_frames

TableFormat = Literal["parquet", "csv"]
TABLE_FORMATS: tuple[TableFormat, ...] = ("parquet", "csv")

EPISODE_COLUMNS: list[tuple[str, pa.DataType]] = [
    ("rgame/session", pa.string()),
    ("rgame/participant_index", pa.int64()),
    ("rgame/participant_id", pa.int64()),
    ("rgame/condition", pa.string()),
    ("rgame/trial_index", pa.int64()),
    ("rgame/practice", pa.bool_()),
    ("rgame/start_location", pa.int64()),
    ("rgame/episode_number", pa.int64()),
    ("rgame/success", pa.bool_()),
]


def _episode_arrays(ep: EpisodeRef, session: str, m: int) -> list[pa.Array]:
    values: list[Any] = [
        session,
        ep.participant_index,
        ep.participant_id,
        ep.condition,
        ep.trial_index,
        ep.practice,
        ep.start_location,
        ep.number,
        ep.success,
    ]
    return [pa.array([v] * m, t) for v, (_, t) in zip(values, EPISODE_COLUMNS, strict=True)]


def _flat_fields(schema: pa.Schema, names: dict[str, list[str]]) -> list[pa.Field]:
    out = []
    for f in schema:
        if pa.types.is_fixed_size_list(f.type):
            out += [pa.field(f"{f.name}.{d}", f.type.value_type) for d in names[f.name]]
        else:
            out.append(f)
    return out


def _flatten(batch: pa.RecordBatch, schema: pa.Schema) -> list[pa.Array]:
    cols = []
    for f in schema:
        col = batch.column(f.name)
        if pa.types.is_fixed_size_list(f.type):
            dim = f.type.list_size
            mat = col.flatten().to_numpy().reshape(len(col), dim)
            cols += [pa.array(np.ascontiguousarray(mat[:, j])) for j in range(dim)]
        else:
            cols.append(col)
    return cols


def write_study_table(
    engine: Engine,
    study_id: int,
    path: str | Path,
    fmt: TableFormat,
    *,
    include_excluded: bool = False,
    batch_rows: int = BATCH_ROWS,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Write study ``study_id``'s frames to the file ``path`` as ``fmt`` (module
    docstring); returns ``{"format", "total_episodes", "total_frames", "columns"}``.
    ``progress(frames done, frames in all)`` after each batch; ``LookupError`` for an
    unknown study, ``ValueError`` for an unknown format."""
    if fmt not in TABLE_FORMATS:
        raise ValueError(f"format must be one of {TABLE_FORMATS}, got {fmt!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sf = study_frames(engine, study_id, include_excluded=include_excluded)
    with Session(engine) as db:
        ids = sorted({e.session_id for e in sf.episodes})
        q = select(PlaySession.id, PlaySession.public_id).where(PlaySession.id.in_(ids))
        public: dict[int, str] = {i: p for i, p in db.execute(q)} if ids else {}
    names = {
        "observation.state": sf.perception_names,
        "action": sf.actuation_names,
        "complementary_info.policy_action": sf.actuation_names,
    }
    frame_fields = list(sf.schema) if fmt == "parquet" else _flat_fields(sf.schema, names)
    out_schema = pa.schema([pa.field(n, t) for n, t in EPISODE_COLUMNS] + frame_fields)
    writer: Any = (
        pq.ParquetWriter(path, out_schema, use_dictionary=["rgame/session", "rgame/condition"])
        if fmt == "parquet"
        else pacsv.CSVWriter(path, out_schema)
    )
    total = episodes = 0
    try:
        with engine.connect() as conn:
            for ep in sf.episodes:
                n = 0
                for batch in sf.episode_batches(conn, ep, episodes, total, batch_rows):
                    m = batch.num_rows
                    frame_cols = batch.columns if fmt == "parquet" else _flatten(batch, sf.schema)
                    arrays = _episode_arrays(ep, public.get(ep.session_id, ""), m) + list(
                        frame_cols
                    )
                    out = pa.RecordBatch.from_arrays(arrays, schema=out_schema)
                    if fmt == "parquet":
                        writer.write_batch(out, row_group_size=batch_rows)
                    else:
                        writer.write_batch(out)
                    n += m
                    if progress is not None:
                        progress(total + n, sf.total_rows)
                if n:
                    episodes += 1
                    total += n
    finally:
        writer.close()
    return {
        "format": fmt,
        "total_episodes": episodes,
        "total_frames": total,
        "columns": out_schema.names,
    }
