"""The crowd trainer's read of the per-tick log: the rows of a scope's sessions stored after
a given ``samples.id``, in stored order, a chunk at a time as raw columns (vectors decoded
in bulk from their float32 bytes), never the whole log at once.

:class:`~backend.crowd.pool.PairPool` re-aligns the demonstrator actions to their frames
itself, as :mod:`backend.storage.demonstrations` does for whole sessions.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
from sqlalchemy import Engine, LargeBinary, Select, select, type_coerce

from backend.crowd.pool import LogRows
from backend.storage.models import VECTOR_DTYPE, PlaySession, SampleRecord


def _decode(blobs: Sequence[bytes], dim: int) -> np.ndarray:
    if not blobs:
        return np.zeros((0, dim), np.float32)
    return np.frombuffer(b"".join(blobs), dtype=VECTOR_DTYPE).reshape(len(blobs), dim)


def iter_log_rows(
    engine: Engine,
    sessions: Select[tuple[int]],
    *,
    after_id: int = 0,
    d_in: int,
    d_out: int,
    chunk: int = 5000,
) -> Iterator[LogRows]:
    """The log rows of the sessions ``sessions`` selects (a one-column select of session
    ids) stored after ``samples.id`` ``after_id``, in stored order, ``chunk`` rows at a
    time; each row with its session's user. Memory: one chunk."""
    s = SampleRecord.__table__.c
    q = (
        select(
            s.id,
            s.session_id,
            PlaySession.user_id,
            s.tick,
            s.frame_answered,
            s.wall_time,
            type_coerce(s.perception, LargeBinary),
            type_coerce(s.demonstrator_action, LargeBinary),
        )
        .join(PlaySession, PlaySession.id == s.session_id)
        .where(s.id > after_id, s.session_id.in_(sessions))
        .order_by(s.id)
    )
    with engine.connect() as conn:
        result = conn.execution_options(yield_per=chunk).execute(q)
        for part in result.partitions():
            ids, sids, uids, ticks, frames, wall, percs, acts = zip(*part, strict=True)
            has = np.array([a is not None for a in acts], dtype=bool)
            actions = np.zeros((len(part), d_out), np.float32)
            if has.any():
                actions[has] = _decode([bytes(a) for a in acts if a is not None], d_out)
            yield LogRows(
                ids=np.array(ids, dtype=np.int64),
                sessions=np.array(sids, dtype=np.int64),
                users=np.array([-1 if u is None else u for u in uids], dtype=np.int64),
                ticks=np.array(ticks, dtype=np.int64),
                frames=np.array([-1 if f is None else f for f in frames], dtype=np.int64),
                wall=np.array(wall, dtype=np.float64),
                perceptions=_decode([bytes(p) for p in percs], d_in),
                actions=actions,
                has_action=has,
            )
