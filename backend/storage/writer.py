"""Batched writer of the per-tick log (``samples`` table).

The session's event loop calls :meth:`SampleWriter.add` once per tick (cheap: the sample is
encoded to a row and appended to a buffer under a lock); a worker thread calls
:meth:`SampleWriter.flush` when :meth:`SampleWriter.due` says so (``batch_size`` rows
pending or ``flush_interval`` seconds since the last flush), and :meth:`SampleWriter.close`
at disconnect or shutdown. A flush is one transaction with one executemany INSERT
(SQLAlchemy Core).

Durability: a row is *acknowledged* when the flush that carried it returns. A flush that
fails puts its rows back at the head of the buffer, in order, and re-raises, so nothing is
dropped and the next flush retries them. Retries are idempotent: rows are inserted with
``ON CONFLICT (session_id, tick) DO NOTHING`` (SQLite and PostgreSQL), so a batch whose
commit reached the database before the error was reported is not written twice — each tick
is stored exactly once.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Engine, Insert, insert
from sqlalchemy.dialects import postgresql, sqlite

from backend.storage.models import SampleRecord, encode_vector


class LoggedTick(Protocol):
    """What the writer reads from a tick (``backend.loop.Sample`` has all of it)."""

    tick: int
    nominal_time: float
    wall_time: float
    perception: np.ndarray
    demonstrator_action: np.ndarray | None
    demonstrator_frame: int | None
    learner_action: np.ndarray
    learner_confidence: float
    source: Any
    confidence: float
    intervention: bool
    demonstration_requested: bool
    applied_action: np.ndarray
    learned: bool
    sim_version: str
    sim_state: Mapping[str, Any] | None
    info: Mapping[str, Any]


def _np_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def _jsonable(x: Mapping[str, Any] | None) -> dict[str, Any] | None:
    # Round trip now: the buffered row becomes an immutable copy, and a value that cannot
    # be stored fails here, in add(), instead of poisoning a whole batch at flush time.
    if x is None:
        return None
    return json.loads(json.dumps(x, default=_np_default, allow_nan=False))


def sample_row(
    sample: LoggedTick, session_id: int, episode_id: int | None = None
) -> dict[str, Any]:
    """The ``samples`` row for one tick (vectors encoded as float32 bytes).

    Raises
    ------
    ValueError
        If a vector is not finite or 1-D, or the JSON fields are not serialisable.
    """
    demo = sample.demonstrator_action
    try:
        return {
            "session_id": int(session_id),
            "episode_id": None if episode_id is None else int(episode_id),
            "tick": int(sample.tick),
            "frame_answered": (
                None if sample.demonstrator_frame is None else int(sample.demonstrator_frame)
            ),
            "nominal_time": float(sample.nominal_time),
            "wall_time": float(sample.wall_time),
            "perception": encode_vector(sample.perception),
            "demonstrator_action": None if demo is None else encode_vector(demo),
            # A broken learner's NaN output is logged as 0 (it never had control: its
            # confidence counted as 0) rather than refusing the whole tick.
            "learner_action": encode_vector(
                np.nan_to_num(sample.learner_action, nan=0.0, posinf=0.0, neginf=0.0)
            ),
            "learner_confidence": float(sample.learner_confidence),
            "source": str(getattr(sample.source, "value", sample.source)),
            "confidence": float(sample.confidence),
            "intervention": bool(sample.intervention),
            "applied_action": encode_vector(sample.applied_action),
            "demonstration_requested": bool(sample.demonstration_requested),
            "learned": bool(sample.learned),
            "sim_state": _jsonable(sample.sim_state),
            "sim_version": str(sample.sim_version),
            "info": _jsonable(sample.info),
        }
    except TypeError as exc:
        raise ValueError(f"tick {sample.tick}: {exc}") from exc


class WriterClosedError(RuntimeError):
    """add() after close()."""


class SampleWriter:
    """Buffer ticks and bulk-insert them.

    Parameters
    ----------
    engine
        Where to write (the ``samples`` table must exist: migrate first).
    batch_size
        :meth:`due` turns true when this many rows are pending.
    flush_interval
        ... or when this many seconds passed since the last flush with rows pending.
    clock
        Monotonic clock in seconds (injectable for tests).

    Examples
    --------
    >>> with SampleWriter(engine) as w:  # doctest: +SKIP
    ...     loop.run(300, on_sample=lambda s: w.add(s, session_id=sid))
    """

    def __init__(
        self,
        engine: Engine,
        *,
        batch_size: int = 256,
        flush_interval: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if batch_size < 1 or flush_interval <= 0:
            raise ValueError("batch_size must be >= 1 and flush_interval > 0")
        self.engine = engine
        self.batch_size = int(batch_size)
        self.flush_interval = float(flush_interval)
        self._clock = clock
        self._rows: list[dict[str, Any]] = []
        self._lock = threading.Lock()  # guards _rows and _closed
        self._flush_lock = threading.Lock()  # one flush at a time keeps rows in order
        self._last_flush = clock()
        self._closed = False
        self.written = 0
        self._stmt = self._insert()

    def _insert(self) -> Insert:
        table = SampleRecord.__table__
        name = self.engine.dialect.name
        if name == "postgresql":
            return postgresql.insert(table).on_conflict_do_nothing(
                index_elements=["session_id", "tick"]
            )
        if name == "sqlite":
            return sqlite.insert(table).on_conflict_do_nothing(
                index_elements=["session_id", "tick"]
            )
        return insert(table)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._rows)

    @property
    def closed(self) -> bool:
        return self._closed

    def add(self, sample: LoggedTick, *, session_id: int, episode_id: int | None = None) -> bool:
        """Buffer one tick. Returns :meth:`due` (whether the caller should flush now).

        Raises
        ------
        ValueError
            If the sample cannot be stored (nothing is buffered).
        WriterClosedError
            After :meth:`close`.
        """
        row = sample_row(sample, session_id, episode_id)
        with self._lock:
            if self._closed:
                raise WriterClosedError("the writer is closed")
            self._rows.append(row)
        return self.due()

    def due(self) -> bool:
        """True when ``batch_size`` rows are pending or the interval has passed."""
        with self._lock:
            n = len(self._rows)
        if n >= self.batch_size:
            return True
        return n > 0 and self._clock() - self._last_flush >= self.flush_interval

    def flush(self) -> int:
        """Write every pending row in one transaction; returns how many rows were sent.

        On failure the rows go back to the buffer (ahead of any added meanwhile) and the
        exception propagates.
        """
        with self._flush_lock:
            with self._lock:
                batch, self._rows = self._rows, []
            if not batch:
                self._last_flush = self._clock()
                return 0
            try:
                with self.engine.begin() as conn:
                    conn.execute(self._stmt, batch)
            except BaseException:
                with self._lock:
                    self._rows[:0] = batch
                raise
            self.written += len(batch)
            self._last_flush = self._clock()
            return len(batch)

    def close(self) -> None:
        """Refuse further rows and flush what is pending. If that flush fails, the writer
        reopens (rows kept) and the error propagates, so the caller can retry."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self.flush()
        except BaseException:
            with self._lock:
                self._closed = False
            raise

    def __enter__(self) -> SampleWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
