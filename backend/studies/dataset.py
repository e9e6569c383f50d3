"""A whole study as one LeRobotDataset v3 (``codebase_version`` ``v3.0``), streamed.

Every trial of every participant (the practice trial too, marked) is an episode: each of
its session's logged episodes with ticks, in the order participants arrived, then trial,
then episode. Participants excluded by the researcher are left out unless asked for.
Frames are the ticks, ordered by tick; the files::

    meta/info.json                              fps, features (dtype, shape, names), paths
    meta/stats.json                             mean/std/min/max/count per numeric feature
    meta/tasks.parquet                          the study's task (index: its description)
    meta/episodes/chunk-000/file-000.parquet    per episode: length, row range, file, and
                                                the participant, condition, start, trial
    data/chunk-000/file-NNN.parquet             the frames (a new file every
                                                ``FRAMES_PER_FILE`` frames)

Per frame:

=====================================  =========  ==============================================
feature                                dtype      what it is
=====================================  =========  ==============================================
``observation.state``                  float32    the perception (24-D on the AIBO)
``action``                             float32    the applied action (whoever chose it)
``next.reward``                        float32    1 on a tick that scored a goal (score tasks);
                                                  the goalie: 1 on the last frame of a
                                                  successful episode; else 0
``next.done``                          bool       the episode's last frame
``complementary_info.is_intervention`` bool       the demonstrator's action was applied (it
                                                  took over from the learner or the default
                                                  controller)
``complementary_info.source``          int64      :data:`SOURCE_CODES`: 0 human, 1 learner,
                                                  2 default controller, 3 hand-coded
                                                  controller (an ``hcc`` or ``hgc`` session's
                                                  demonstrator)
``complementary_info.policy_action``   float32    the learner's proposal
``complementary_info.confidence``      float32    the learner's confidence in it
``complementary_info.demonstration_``  bool       the loop asked for a demonstration
``requested``
``complementary_info.collector_id``    int64      the participant: 0, 1, … in order of arrival
                                                  (no account or platform id)
``complementary_info.collector_``      float32    their data-based reliability (the study's
``reliability``                                   newest crowd version's estimate, else the
                                                  participant table's; NaN if not judged)
``timestamp``, ``frame_index``,        float32,   LeRobot's own: ``frame_index / fps``, the
``episode_index``, ``index``,          int64      frame in its episode, the episode, the frame
``task_index``                                    in the dataset, 0
=====================================  =========  ==============================================

Per episode, beside LeRobot's columns: ``rgame/participant_index``, ``rgame/participant_id``
(the participants CSV's ``participant``, to join the two), ``rgame/condition``,
``rgame/start_location`` (1-based), ``rgame/trial_index`` (0: the practice), ``rgame/practice``,
``rgame/success`` (the trial's outcome), ``rgame/episode_number`` (in its session).

Memory: one database batch of at most ``batch_rows`` ticks at a time (a row group each);
the statistics are merged batch by batch, the episode table grows by a row per episode.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from sqlalchemy import Engine, Integer, LargeBinary, String, Text, cast, func, select, type_coerce
from sqlalchemy.orm import Session

from backend.crowd.scope import study_scope_key
from backend.crowd.versions import latest_version
from backend.protocol import Source
from backend.sessions.factory import platform_spaces
from backend.sim.platform import TICK_HZ
from backend.sim.task import get_task
from backend.storage.dataset import (
    CHUNKS_SIZE,
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_PATH,
    ROW_GROUP_ROWS,
    RunningStats,
    tasks_table,
)
from backend.storage.models import (
    VECTOR_DTYPE,
    Episode,
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    PlaySession,
    SampleRecord,
    Study,
    StudyCondition,
)
from backend.studies import reliability as participant_reliability

BATCH_ROWS = ROW_GROUP_ROWS
FRAMES_PER_FILE = 1_000_000
"""Frames per data file (≈ 250 MB of AIBO frames: LeRobot's own files are ~100 MB, so a
reader never needs more than one file's row groups at a time either way)."""

SOURCE_CODES = {"human": 0, "learner": 1, "default": 2, "hcc": 3}
"""``complementary_info.source``: who chose the applied action."""

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class EpisodeRef:
    """One episode to export and what its rows say about it."""

    episode_id: int
    session_id: int
    number: int
    participant_index: int
    participant_id: int  # the participants CSV's ``participant``
    user_id: int
    condition: str
    start_location: int | None
    trial_index: int
    practice: bool
    success: bool | None
    hcc_source: bool  # the session's demonstrator is a hand-coded controller


def study_episodes(
    db: Session, study: Study, *, include_excluded: bool = False
) -> list[EpisodeRef]:
    """The study's episodes in export order (module docstring)."""
    q = (
        select(
            Participant.id,
            Participant.user_id,
            Participant.status,
            StudyCondition.name,
            ParticipantTrial.index,
            ParticipantTrial.practice,
            ParticipantTrial.start_location,
            ParticipantTrial.success,
            ParticipantTrial.session_id,
            PlaySession.demonstrator,
        )
        .join(StudyCondition, StudyCondition.id == Participant.condition_id)
        .join(ParticipantTrial, ParticipantTrial.participant_id == Participant.id)
        .join(PlaySession, PlaySession.id == ParticipantTrial.session_id)
        .where(Participant.study_id == study.id)
        .order_by(Participant.arrived_at, Participant.id, ParticipantTrial.index)
    )
    index: dict[int, int] = {}
    trials = []
    for pid, uid, st, cond, k, practice, start, success, sid, demo in db.execute(q):
        # the index counts every participant, so it is the same with or without the excluded
        index.setdefault(pid, len(index))
        if st is ParticipantStatus.EXCLUDED and not include_excluded:
            continue
        trials.append((index[pid], pid, uid, cond, k, practice, start, success, sid, demo))
    if not trials:
        return []
    eps: dict[int, list[tuple[int, int]]] = {}
    for ep_id, sid, number in db.execute(
        select(Episode.id, Episode.session_id, Episode.number)
        .where(Episode.session_id.in_([t[8] for t in trials]))
        .order_by(Episode.session_id, Episode.number)
    ):
        eps.setdefault(sid, []).append((ep_id, number))
    out = []
    for pidx, pid, uid, cond, k, practice, start, success, sid, demo in trials:
        for ep_id, number in eps.get(sid, []):
            out.append(
                EpisodeRef(
                    ep_id,
                    sid,
                    number,
                    pidx,
                    pid,
                    uid,
                    cond,
                    start,
                    k,
                    bool(practice),
                    success,
                    demo in ("hcc", "hgc"),
                )
            )
    return out


def collector_reliability(db: Session, study: Study) -> dict[int, float]:
    """User id -> data-based reliability: the study's newest crowd version's estimate, else
    the participant table's (:mod:`backend.studies.reliability`)."""
    v = latest_version(db, study_scope_key(study.id))
    if v is not None:
        return {
            int(d["user_id"]): float(d["reliability"])
            for d in v.demonstrators
            if d.get("reliability") is not None
        }
    by_participant = participant_reliability.estimate(db, study)
    users = dict(db.execute(select(Participant.id, Participant.user_id)).all())
    return {int(users[p]): j.reliability for p, j in by_participant.items() if p in users}


def _matrix(blobs: Sequence[bytes | None], dim: int) -> np.ndarray:
    """Rows of float32 vectors from their stored bytes (one join, one ``frombuffer``)."""
    return np.frombuffer(b"".join(blobs), dtype=VECTOR_DTYPE).reshape(len(blobs), dim)  # type: ignore[arg-type]


def _list_array(x: np.ndarray) -> pa.Array:
    dim = x.shape[1]
    child = pa.array(np.ascontiguousarray(x, dtype=np.float32).reshape(-1), pa.float32())
    return pa.FixedSizeListArray.from_arrays(child, dim)


def features(n_in: int, n_out: int, perception: Sequence[str], actuation: Sequence[str]):
    """The frames' features: name -> (Arrow type, info.json entry)."""

    def f(dtype: str, shape: list[int], names: Any = None) -> dict[str, Any]:
        return {"dtype": dtype, "shape": shape, "names": names}

    vec_in, vec_out = pa.list_(pa.float32(), n_in), pa.list_(pa.float32(), n_out)
    return {
        "observation.state": (vec_in, f("float32", [n_in], list(perception))),
        "action": (vec_out, f("float32", [n_out], list(actuation))),
        "next.reward": (pa.float32(), f("float32", [1])),
        "next.done": (pa.bool_(), f("bool", [1])),
        "complementary_info.is_intervention": (pa.bool_(), f("bool", [1])),
        "complementary_info.source": (pa.int64(), f("int64", [1])),
        "complementary_info.policy_action": (vec_out, f("float32", [n_out], list(actuation))),
        "complementary_info.confidence": (pa.float32(), f("float32", [1])),
        "complementary_info.demonstration_requested": (pa.bool_(), f("bool", [1])),
        "complementary_info.collector_id": (pa.int64(), f("int64", [1])),
        "complementary_info.collector_reliability": (pa.float32(), f("float32", [1])),
        "timestamp": (pa.float32(), f("float32", [1])),
        "frame_index": (pa.int64(), f("int64", [1])),
        "episode_index": (pa.int64(), f("int64", [1])),
        "index": (pa.int64(), f("int64", [1])),
        "task_index": (pa.int64(), f("int64", [1])),
    }


_COLUMNS = (
    type_coerce(SampleRecord.perception, LargeBinary),
    type_coerce(SampleRecord.applied_action, LargeBinary),
    type_coerce(SampleRecord.learner_action, LargeBinary),
    type_coerce(SampleRecord.source, String),
    SampleRecord.learner_confidence,
    type_coerce(SampleRecord.demonstration_requested, Integer),
    # a goal this tick (the other robot's are "other_goal"; the flag is "ball_in_goal")
    type_coerce(cast(SampleRecord.info, Text).like('%"goal"%'), Integer),
)


@dataclass
class StudyFrames:
    """A study's frames to export: its episodes in export order, and everything needed to
    turn their logged ticks into Arrow batches of :func:`features` (shared by the LeRobot
    export and the flat tables of :mod:`backend.studies.table_export`)."""

    study_id: int
    platform: str
    task_name: str | None
    episodes: list[EpisodeRef]
    reliability: dict[int, float]
    total_rows: int
    n_in: int
    n_out: int
    feats: dict[str, tuple[pa.DataType, dict[str, Any]]]
    schema: pa.Schema
    goalie: bool
    task_text: str
    perception_names: list[str]
    actuation_names: list[str]

    def episode_batches(
        self, conn: Any, ep: EpisodeRef, k: int, total: int, batch_rows: int
    ) -> Iterator[pa.RecordBatch]:
        """Episode ``ep`` (the ``k``-th exported, its frames from dataset index ``total``)
        as batches of at most ``batch_rows`` frames read by ``conn``, the last one
        finished (``next.done``, the goalie's reward); nothing for an episode without
        ticks. One batch is held back: the episode's last frame is only known at its end."""
        result = conn.execution_options(yield_per=batch_rows).execute(
            select(*_COLUMNS)
            .where(SampleRecord.episode_id == ep.episode_id)
            .order_by(SampleRecord.tick)
        )
        n = 0
        last: pa.RecordBatch | None = None
        for rows in result.partitions():
            batch = _batch(
                rows, ep, k, n, total, self.n_in, self.n_out, self.reliability, self.schema
            )
            n += batch.num_rows
            if last is not None:
                yield last
            last = batch
        if last is not None:
            yield _finish(last, self.goalie and bool(ep.success), self.schema)


def study_frames(engine: Engine, study_id: int, *, include_excluded: bool = False) -> StudyFrames:
    """What :class:`StudyFrames` needs, read in one short database session
    (``LookupError`` for an unknown study)."""
    with Session(engine) as db:
        study = db.get(Study, study_id)
        if study is None:
            raise LookupError(f"no study {study_id}")
        episodes = study_episodes(db, study, include_excluded=include_excluded)
        reliability = collector_reliability(db, study)
        platform, task_name = study.platform, study.task
        total_rows = 0
        if episodes:
            total_rows = int(
                db.scalar(
                    select(func.count(SampleRecord.id)).where(
                        SampleRecord.episode_id.in_([e.episode_id for e in episodes])
                    )
                )
                or 0
            )
    perception, actuation = platform_spaces(platform)
    n_in, n_out = len(perception), len(actuation)
    feats = features(n_in, n_out, perception.names, actuation.names)
    return StudyFrames(
        study_id=study_id,
        platform=platform,
        task_name=task_name,
        episodes=episodes,
        reliability=reliability,
        total_rows=total_rows,
        n_in=n_in,
        n_out=n_out,
        feats=feats,
        schema=pa.schema([(name, t) for name, (t, _) in feats.items()]),
        goalie=task_name is not None and get_task(task_name).game == "goalie",
        task_text=get_task(task_name).description if task_name else "move like the target",
        perception_names=list(perception.names),
        actuation_names=list(actuation.names),
    )


def write_study_lerobot(
    engine: Engine,
    study_id: int,
    root: str | Path,
    *,
    include_excluded: bool = False,
    batch_rows: int = BATCH_ROWS,
    frames_per_file: int = FRAMES_PER_FILE,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Write study ``study_id`` as a LeRobotDataset v3 under ``root`` (module docstring);
    returns ``info.json``. ``progress(frames done, frames in all)`` after each batch."""
    root = Path(root)
    sf = study_frames(engine, study_id, include_excluded=include_excluded)
    feats, schema, task_text = sf.feats, sf.schema, sf.task_text
    stats = {n: RunningStats(spec["shape"][0]) for n, (_, spec) in feats.items()}
    ep_rows: list[dict[str, Any]] = []
    total, file_index, file_rows = 0, 0, 0
    writer: pq.ParquetWriter | None = None

    def open_writer() -> pq.ParquetWriter:
        path = root / DATA_PATH.format(chunk_index=0, file_index=file_index)
        path.parent.mkdir(parents=True, exist_ok=True)
        # no dictionary pages: the columns are vectors and floats, nearly all distinct
        return pq.ParquetWriter(path, schema, use_dictionary=False)

    try:
        with engine.connect() as conn:
            for ep in sf.episodes:
                if writer is None or file_rows >= frames_per_file:
                    if writer is not None:
                        writer.close()
                        file_index += 1
                    writer, file_rows = open_writer(), 0
                k, n = len(ep_rows), 0
                for batch in sf.episode_batches(conn, ep, k, total, batch_rows):
                    _write(writer, batch, stats, batch_rows)
                    n += batch.num_rows
                    if progress is not None:
                        progress(total + n, sf.total_rows)
                if n == 0:
                    continue
                ep_rows.append(
                    {
                        "episode_index": k,
                        "tasks": [task_text],
                        "length": n,
                        "data/chunk_index": 0,
                        "data/file_index": file_index,
                        "dataset_from_index": total,
                        "dataset_to_index": total + n,
                        "meta/episodes/chunk_index": 0,
                        "meta/episodes/file_index": 0,
                        "rgame/participant_index": ep.participant_index,
                        "rgame/participant_id": ep.participant_id,
                        "rgame/condition": ep.condition,
                        "rgame/start_location": ep.start_location,
                        "rgame/trial_index": ep.trial_index,
                        "rgame/practice": ep.practice,
                        "rgame/success": ep.success,
                        "rgame/episode_number": ep.number,
                    }
                )
                total += n
                file_rows += n
    finally:
        if writer is not None:
            writer.close()
    if writer is None:  # no episodes: an empty data file keeps the layout whole
        writer = open_writer()
        writer.close()
    ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(_episodes_table(ep_rows), ep_file)
    pq.write_table(tasks_table(task_text), root / "meta" / "tasks.parquet")
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": sf.platform,
        "total_episodes": len(ep_rows),
        "total_frames": total,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": TICK_HZ,
        "splits": {"train": f"0:{len(ep_rows)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": {name: spec for name, (_, spec) in feats.items()},
        "rgame": {
            "study_id": study_id,
            "task": sf.task_name,
            "include_excluded": include_excluded,
            "source_codes": SOURCE_CODES,
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "stats.json").write_text(
        json.dumps({n: s.to_dict() for n, s in stats.items()}, indent=2)
    )
    return info


def _batch(
    rows: Sequence[Any],
    ep: EpisodeRef,
    k: int,
    offset: int,
    total: int,
    n_in: int,
    n_out: int,
    reliability: dict[int, float],
    schema: pa.Schema,
) -> pa.RecordBatch:
    perc, applied, proposal, source, conf, requested, goal = zip(*rows, strict=True)
    m = len(rows)
    names = np.array(source)
    demo = SOURCE_CODES["hcc" if ep.hcc_source else "human"]
    src = np.full(m, SOURCE_CODES["default"], dtype=np.int64)
    src[names == Source.DEMONSTRATOR.value] = demo
    src[names == Source.LEARNER.value] = SOURCE_CODES["learner"]
    frames = np.arange(offset, offset + m, dtype=np.int64)
    rel = reliability.get(ep.user_id, math.nan)
    cols = {
        "observation.state": _list_array(_matrix(perc, n_in)),
        "action": _list_array(_matrix(applied, n_out)),
        "next.reward": pa.array(np.array(goal, dtype=bool).astype(np.float32)),
        "next.done": pa.array(np.zeros(m, dtype=bool)),
        "complementary_info.is_intervention": pa.array(
            np.isin(src, (SOURCE_CODES["human"], SOURCE_CODES["hcc"]))
        ),
        "complementary_info.source": pa.array(src),
        "complementary_info.policy_action": _list_array(_matrix(proposal, n_out)),
        "complementary_info.confidence": pa.array(np.array(conf, dtype=np.float32)),
        "complementary_info.demonstration_requested": pa.array(np.array(requested, dtype=bool)),
        "complementary_info.collector_id": pa.array(np.full(m, ep.participant_index, np.int64)),
        "complementary_info.collector_reliability": pa.array(np.full(m, rel, np.float32)),
        "timestamp": pa.array((frames / TICK_HZ).astype(np.float32)),
        "frame_index": pa.array(frames),
        "episode_index": pa.array(np.full(m, k, np.int64)),
        "index": pa.array(np.arange(total + offset, total + offset + m, dtype=np.int64)),
        "task_index": pa.array(np.zeros(m, np.int64)),
    }
    return pa.RecordBatch.from_arrays([cols[f.name] for f in schema], schema=schema)


def _finish(batch: pa.RecordBatch, success_reward: bool, schema: pa.Schema) -> pa.RecordBatch:
    """The episode's last batch: ``next.done`` on its last frame, and for the goalie the
    episode's success as that frame's reward."""
    m = batch.num_rows
    done = np.zeros(m, dtype=bool)
    done[-1] = True
    reward = batch.column("next.reward").to_numpy(zero_copy_only=False).copy()
    if success_reward:
        reward[-1] = 1.0
    cols = {f.name: batch.column(f.name) for f in schema}
    cols["next.done"] = pa.array(done)
    cols["next.reward"] = pa.array(reward.astype(np.float32))
    return pa.RecordBatch.from_arrays([cols[f.name] for f in schema], schema=schema)


def _write(
    writer: pq.ParquetWriter,
    batch: pa.RecordBatch,
    stats: dict[str, RunningStats],
    batch_rows: int,
) -> None:
    for name, s in stats.items():
        col = batch.column(name)
        if pa.types.is_fixed_size_list(col.type):
            s.add(col.flatten().to_numpy().reshape(len(col), -1))
        else:
            s.add(col.to_numpy(zero_copy_only=False).astype(np.float64))
    writer.write_batch(batch, row_group_size=batch_rows)


def _episodes_table(rows: list[dict[str, Any]]) -> pa.Table:
    schema = pa.schema(
        [
            ("episode_index", pa.int64()),
            ("tasks", pa.list_(pa.string())),
            ("length", pa.int64()),
            ("data/chunk_index", pa.int64()),
            ("data/file_index", pa.int64()),
            ("dataset_from_index", pa.int64()),
            ("dataset_to_index", pa.int64()),
            ("meta/episodes/chunk_index", pa.int64()),
            ("meta/episodes/file_index", pa.int64()),
            ("rgame/participant_index", pa.int64()),
            ("rgame/participant_id", pa.int64()),
            ("rgame/condition", pa.string()),
            ("rgame/start_location", pa.int64()),
            ("rgame/trial_index", pa.int64()),
            ("rgame/practice", pa.bool_()),
            ("rgame/success", pa.bool_()),
            ("rgame/episode_number", pa.int64()),
        ]
    )
    return pa.Table.from_pylist(rows, schema=schema)
