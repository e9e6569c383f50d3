"""Batched writer of the per-tick log (``samples`` table).

The session's event loop calls :meth:`SampleWriter.add` once per tick (cheap, ≈ 10 µs: the
sample is encoded to a plain tuple — vectors to float32 bytes in one numpy pass, JSON fields
to text — and appended to a buffer under a lock); a worker thread calls
:meth:`SampleWriter.flush` when :meth:`SampleWriter.due` says so (``batch_size`` rows
pending or ``flush_interval`` seconds since the last flush), and :meth:`SampleWriter.close`
at disconnect or shutdown. A flush is one transaction: on SQLite one prepared INSERT run by
the driver's ``executemany``; on PostgreSQL (psycopg 3) a ``COPY`` into a per-connection
temporary staging table and one ``INSERT … SELECT … ORDER BY`` (tick order kept); elsewhere
SQLAlchemy Core executemany (``method="core"``, also the benchmarks' baseline).

Durability: a row is *acknowledged* when the flush that carried it returns. A flush that
fails puts its rows back at the head of the buffer, in order, and re-raises, so nothing is
dropped and the next flush retries them. Retries are idempotent: rows are inserted with
``ON CONFLICT (session_id, tick) DO NOTHING`` (SQLite; on PostgreSQL, whose ``samples``
is partitioned by ``wall_time``, ``(session_id, tick, wall_time)``: a buffered row keeps
its ``wall_time``, so a retry carries the same one), so a batch whose
commit reached the database before the error was reported is not written twice — each tick
is stored exactly once. A process killed outright loses what is buffered: at most
``batch_size`` rows, or ``flush_interval`` seconds of them, plus the flush in flight.

Storage faults. While flushes fail (the database is down, read-only, or the disk is full),
:meth:`SampleWriter.due` backs off exponentially (from ``retry_base`` seconds up to
``retry_max``) instead of hammering the database, and :meth:`SampleWriter.status` says since
when and why. The buffer is bounded by the callers, not by dropping rows: :attr:`held` turns
true once ``max_pending`` rows wait or flushes have failed for ``max_backlog_seconds``, and
the live sessions stop ticking while it is (``backend.sessions.live``); the next successful
flush writes the whole backlog and clears it. A broken pooled connection is replaced on the
next flush (the engine's ``pool_pre_ping``); a connection a flush (or any statement on the
engine) failed on with a transient error is discarded (:func:`discard_connections_on_outage`),
and a new connection gets its own COPY staging table (the pool clears ``conn.info`` when it
reconnects, which is where the flag lives).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
from sqlalchemy import Connection, Engine, Insert, event, insert
from sqlalchemy import exc as sa_exc
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import ExceptionContext

from backend.core.config import Settings
from backend.storage.models import VECTOR_DTYPE, SampleRecord, sample_key

# The writer's defaults are the service settings' (one source: backend/core/config.py).
_DEFAULTS = Settings.model_fields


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


# One encoder for every row (``json.dumps`` with options builds a new one per call).
_JSON = json.JSONEncoder(default=_np_default, allow_nan=False, separators=(",", ":"))


def _json_text(x: Mapping[str, Any] | None) -> str | None:
    # Serialised now: the buffered row holds an immutable copy, and a value that cannot be
    # stored fails here, in add(), instead of poisoning a whole batch at flush time.
    return None if x is None else _JSON.encode(x)


def _vector(v: Any) -> bytes:
    a = np.asarray(v, dtype=VECTOR_DTYPE)
    if a.ndim != 1:
        raise ValueError(f"a vector must be 1-D, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("vector contains NaN or inf")
    return a.tobytes()


def _vectors(
    perception: Any, learner: Any, applied: Any, demo: Any | None
) -> tuple[bytes, bytes, bytes, bytes | None]:
    """The four vectors of a tick as float32 bytes (``demo`` may be None).

    Fast path: one concatenation, one cast, one finiteness check (in float32, so a value
    that overflows float32 is refused too) and slices of one bytes object. Anything odd
    (not 1-D, NaN/inf) takes the per-vector path, which says what is wrong.
    """
    parts = (perception, learner, applied) if demo is None else (perception, learner, applied, demo)
    try:
        c = np.concatenate(parts).astype(VECTOR_DTYPE)
        ok = c.ndim == 1 and bool(np.isfinite(c).all())
    except (ValueError, TypeError):
        ok = False
    if ok:
        buf = c.tobytes()
        i = 4 * len(perception)
        j = i + 4 * len(learner)
        k = j + 4 * len(applied)
        return buf[:i], buf[i:j], buf[j:k], None if demo is None else buf[k:]
    la = np.asarray(learner, dtype=VECTOR_DTYPE)
    if la.ndim == 1 and not np.isfinite(la).all():
        # A broken learner's NaN output is logged as 0 (it never had control: its
        # confidence counted as 0) rather than refusing the whole tick.
        la = np.nan_to_num(la, nan=0.0, posinf=0.0, neginf=0.0)
    return (
        _vector(perception),
        _vector(la),
        _vector(applied),
        None if demo is None else _vector(demo),
    )


# Column order of an encoded row (:func:`encode_row`); ``JSON_COLUMNS`` hold JSON text.
COLUMNS: tuple[str, ...] = (
    "session_id",
    "episode_id",
    "tick",
    "frame_answered",
    "nominal_time",
    "wall_time",
    "perception",
    "demonstrator_action",
    "learner_action",
    "learner_confidence",
    "source",
    "confidence",
    "intervention",
    "applied_action",
    "demonstration_requested",
    "learned",
    "sim_state",
    "sim_version",
    "info",
)
JSON_COLUMNS = ("sim_state", "info")
_JSON_INDEX = tuple(COLUMNS.index(c) for c in JSON_COLUMNS)

Row = tuple[Any, ...]


def encode_row(sample: LoggedTick, session_id: int, episode_id: int | None = None) -> Row:
    """One tick as a ``samples`` row in :data:`COLUMNS` order: vectors as float32 bytes,
    ``sim_state`` / ``info`` as JSON text (what the database stores), plain Python scalars.

    Raises
    ------
    ValueError
        If a vector is not finite or 1-D, or the JSON fields are not serialisable.
    """
    frame = sample.demonstrator_frame
    try:
        perception, learner, applied, demo = _vectors(
            sample.perception,
            sample.learner_action,
            sample.applied_action,
            sample.demonstrator_action,
        )
        source = sample.source
        return (
            int(session_id),
            None if episode_id is None else int(episode_id),
            int(sample.tick),
            None if frame is None else int(frame),
            float(sample.nominal_time),
            float(sample.wall_time),
            perception,
            demo,
            learner,
            float(sample.learner_confidence),
            str(getattr(source, "value", source)),
            float(sample.confidence),
            bool(sample.intervention),
            applied,
            bool(sample.demonstration_requested),
            bool(sample.learned),
            _json_text(sample.sim_state),
            str(sample.sim_version),
            _json_text(sample.info),
        )
    except TypeError as exc:
        raise ValueError(f"tick {sample.tick}: {exc}") from exc


def _row_dict(row: Row) -> dict[str, Any]:
    # For SQLAlchemy Core: its JSON type serialises Python objects itself.
    d = dict(zip(COLUMNS, row, strict=True))
    for c in JSON_COLUMNS:
        if d[c] is not None:
            d[c] = json.loads(d[c])
    return d


def sample_row(
    sample: LoggedTick, session_id: int, episode_id: int | None = None
) -> dict[str, Any]:
    """The ``samples`` row for one tick as a dict (vectors encoded as float32 bytes, JSON
    fields as Python objects), for SQLAlchemy Core.

    Raises
    ------
    ValueError
        If a vector is not finite or 1-D, or the JSON fields are not serialisable.
    """
    return _row_dict(encode_row(sample, session_id, episode_id))


# PostgreSQL SQLSTATEs a retry may cure whatever class the driver maps them to: connection
# exceptions (08), insufficient resources such as a full disk (53), operator intervention
# such as a shutdown (57P), a read-only transaction (25006), serialization and deadlock.
_TRANSIENT_SQLSTATE_PREFIXES = ("08", "53", "57P", "25006", "40001", "40P01")


def is_transient(exc: BaseException) -> bool:
    """Whether a retry may cure ``exc``: the database unreachable or restarting, a broken
    connection, a read-only database or a full disk, a lock or pool timeout (SQLAlchemy's
    ``OperationalError`` / ``InterfaceError`` / ``TimeoutError``, an error on a connection
    it invalidated, or a PostgreSQL SQLSTATE of those kinds). Integrity and programming
    errors are not."""
    if isinstance(exc, sa_exc.OperationalError | sa_exc.InterfaceError | sa_exc.TimeoutError):
        return True
    if not isinstance(exc, sa_exc.DBAPIError):
        return False
    state = getattr(exc.orig, "sqlstate", None)
    return exc.connection_invalidated or (
        isinstance(state, str) and state.startswith(_TRANSIENT_SQLSTATE_PREFIXES)
    )


def _discard_connection_on_outage(ctx: ExceptionContext) -> None:
    """``handle_error`` hook: a transient error discards the connection it happened on (as
    if it were a disconnect, but only that one, not the whole pool), so what the connection
    carries cannot make every retry fail: PostgreSQL applies ``default_transaction_read_
    only`` at connect, so a session opened while the database was read-only stays so."""
    err = ctx.sqlalchemy_exception
    if err is not None and not ctx.is_disconnect and is_transient(err):
        ctx.is_disconnect = True
        ctx.invalidate_pool_on_disconnect = False


def _in_memory(engine: Engine) -> bool:
    # An in-memory SQLite database lives and dies with its one connection.
    db = engine.url.database or ""
    return engine.dialect.name == "sqlite" and (
        db in ("", ":memory:") or "mode=memory" in db or "mode=memory" in str(engine.url)
    )


def discard_connections_on_outage(engine: Engine) -> None:
    """Install :func:`_discard_connection_on_outage` on ``engine`` (idempotent; not for an
    in-memory SQLite database, which discarding its connection would delete); every
    :class:`SampleWriter` does it for its engine, which the sessions' rows and the API share."""
    if _in_memory(engine):
        return
    if not event.contains(engine, "handle_error", _discard_connection_on_outage):
        event.listen(engine, "handle_error", _discard_connection_on_outage)


METHODS = ("auto", "sqlite", "copy", "core")
_STAGE = "rgame_samples_stage"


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
    method
        How a flush writes (see :data:`METHODS`): ``"auto"`` picks the fastest for the
        database — ``"sqlite"`` (one prepared INSERT run by the driver's ``executemany``),
        ``"copy"`` (PostgreSQL with psycopg 3: ``COPY`` into a temporary staging table, then
        one ``INSERT … SELECT … ON CONFLICT DO NOTHING`` in tick order) or ``"core"``
        (SQLAlchemy Core executemany of dicts; any database, and the benchmarks' baseline).
    max_pending, max_backlog_seconds
        The bound of :attr:`held`: this many rows waiting, or flushes failing for this long.
    retry_base, retry_max
        Back-off after a failed flush: the n-th consecutive failure makes :meth:`due` wait
        ``min(retry_max, retry_base · 2**(n-1))`` seconds.

    Examples
    --------
    >>> with SampleWriter(engine) as w:  # doctest: +SKIP
    ...     loop.run(300, on_sample=lambda s: w.add(s, session_id=sid))
    """

    def __init__(
        self,
        engine: Engine,
        *,
        batch_size: int = _DEFAULTS["write_batch_size"].default,
        flush_interval: float = _DEFAULTS["write_interval_seconds"].default,
        clock: Callable[[], float] = time.monotonic,
        method: str = "auto",
        max_pending: int = _DEFAULTS["write_max_pending_rows"].default,
        max_backlog_seconds: float = _DEFAULTS["write_max_backlog_seconds"].default,
        retry_base: float = 0.1,
        retry_max: float = 1.0,
    ) -> None:
        if batch_size < 1 or flush_interval <= 0:
            raise ValueError("batch_size must be >= 1 and flush_interval > 0")
        if max_pending < 1 or max_backlog_seconds <= 0 or retry_base <= 0 or retry_max <= 0:
            raise ValueError("max_pending, max_backlog_seconds and the retry delays must be > 0")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.engine = engine
        self._in_memory = _in_memory(engine)
        discard_connections_on_outage(engine)
        self.batch_size = int(batch_size)
        self.flush_interval = float(flush_interval)
        self._clock = clock
        self._rows: list[Row] = []
        self._lock = threading.Lock()  # guards _rows and _closed
        self._flush_lock = threading.Lock()  # one flush at a time keeps rows in order
        self._last_flush = clock()
        self._closed = False
        self.written = 0
        self.max_pending = int(max_pending)
        self.max_backlog_seconds = float(max_backlog_seconds)
        self.retry_base = float(retry_base)
        self.retry_max = float(retry_max)
        self.failing_since: float | None = None  # clock() of the first failure of a streak
        self.failures = 0  # consecutive failed flushes
        self.failed_flushes = 0  # all failed flushes so far
        self.last_error: str | None = None
        self._retry_at = 0.0
        self.method = self._pick(method)
        self._stmt = self._insert()
        cols = ", ".join(COLUMNS)
        conflict = f"ON CONFLICT ({', '.join(sample_key(engine.dialect.name))}) DO NOTHING"
        marks = ", ".join("?" * len(COLUMNS))
        self._sqlite_sql = f"INSERT INTO samples ({cols}) VALUES ({marks}) {conflict}"
        table = SampleRecord.__table__
        types = ", ".join(f"{c} {table.c[c].type.compile(dialect=engine.dialect)}" for c in COLUMNS)
        # Per connection, emptied by every commit (and gone with a rollback).
        self._stage_ddl = (
            f"CREATE TEMPORARY TABLE IF NOT EXISTS {_STAGE} (n integer, {types}) "
            "ON COMMIT DELETE ROWS"
        )
        self._copy_sql = f"COPY {_STAGE} (n, {cols}) FROM STDIN"
        self._stage_insert = (
            f"INSERT INTO samples ({cols}) SELECT {cols} FROM {_STAGE} ORDER BY n {conflict}"
        )

    def _pick(self, method: str) -> str:
        d = self.engine.dialect
        if method == "auto":
            if d.name == "sqlite":
                return "sqlite"
            if d.name == "postgresql" and d.driver == "psycopg":
                return "copy"
            return "core"
        if method == "sqlite" and d.name != "sqlite":
            raise ValueError("method 'sqlite' needs an SQLite engine")
        if method == "copy" and (d.name, d.driver) != ("postgresql", "psycopg"):
            raise ValueError("method 'copy' needs PostgreSQL with psycopg 3")
        return method

    def _insert(self) -> Insert:
        table = SampleRecord.__table__
        name = self.engine.dialect.name
        if name == "postgresql":
            return postgresql.insert(table).on_conflict_do_nothing(
                index_elements=list(sample_key(name))
            )
        if name == "sqlite":
            return sqlite.insert(table).on_conflict_do_nothing(
                index_elements=list(sample_key(name))
            )
        return insert(table)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._rows)

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def failing(self) -> bool:
        """The last flush failed (and none has succeeded since)."""
        return self.failing_since is not None

    @property
    def held(self) -> bool:
        """The buffer is at its bound: ``max_pending`` rows wait, or flushes have failed for
        ``max_backlog_seconds``. Producers should stop adding until it clears (the next
        successful flush clears it). Cheap: read once per session tick."""
        if len(self._rows) >= self.max_pending:  # len() of a list is atomic under the GIL
            return True
        since = self.failing_since
        return since is not None and self._clock() - since >= self.max_backlog_seconds

    def status(self) -> dict[str, Any]:
        """Health of the write path: ``ok`` (no failure since the last success),
        ``held``, ``pending`` rows, ``written``, ``failing_seconds`` (None when ok),
        ``failures`` (consecutive), ``failed_flushes`` (total), ``last_error``, and the
        bound (``max_pending``, ``max_backlog_seconds``)."""
        since = self.failing_since
        return {
            "ok": since is None,
            "held": self.held,
            "pending": self.pending,
            "written": self.written,
            "failing_seconds": None if since is None else round(self._clock() - since, 3),
            "failures": self.failures,
            "failed_flushes": self.failed_flushes,
            "last_error": self.last_error,
            "max_pending": self.max_pending,
            "max_backlog_seconds": self.max_backlog_seconds,
        }

    def add(self, sample: LoggedTick, *, session_id: int, episode_id: int | None = None) -> bool:
        """Buffer one tick. Returns :meth:`due` (whether the caller should flush now).

        Raises
        ------
        ValueError
            If the sample cannot be stored (nothing is buffered).
        WriterClosedError
            After :meth:`close`.
        """
        row = encode_row(sample, session_id, episode_id)
        with self._lock:
            if self._closed:
                raise WriterClosedError("the writer is closed")
            self._rows.append(row)
            n = len(self._rows)
        if n >= self.batch_size:
            return True
        return self._clock() - self._last_flush >= self.flush_interval

    def due(self) -> bool:
        """True when ``batch_size`` rows are pending or the interval has passed; after a
        failed flush, not before its back-off delay is over."""
        with self._lock:
            n = len(self._rows)
        now = self._clock()
        if n == 0 or (self.failing_since is not None and now < self._retry_at):
            return False
        return n >= self.batch_size or now - self._last_flush >= self.flush_interval

    def _write(self, conn: Connection, batch: list[Row]) -> None:
        if self.method == "sqlite":
            conn.exec_driver_sql(self._sqlite_sql, batch)
        elif self.method == "copy":
            raw = conn.connection.driver_connection
            with raw.cursor() as cur:  # type: ignore[union-attr]
                if not conn.info.get(_STAGE):
                    cur.execute(self._stage_ddl)
                with cur.copy(self._copy_sql) as copy:
                    for i, row in enumerate(batch):
                        copy.write_row((i, *row))
            # Through SQLAlchemy, so errors are wrapped (IntegrityError, ...) as for "core".
            conn.exec_driver_sql(self._stage_insert)
        else:
            conn.execute(self._stmt, [_row_dict(r) for r in batch])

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
            conn: Connection | None = None
            try:
                conn = self.engine.connect()
                with conn.begin():
                    self._write(conn, batch)
                if self.method == "copy":
                    # Committed, so the staging table exists on this connection from now on
                    # (a rollback would have removed it with everything else). conn.info is
                    # the pooled DBAPI connection's: it outlives this checkout.
                    conn.info[_STAGE] = True
            except BaseException as exc:
                with self._lock:
                    self._rows[:0] = batch
                self._failed(exc)
                if conn is not None and not self._in_memory:
                    # The next attempt gets a fresh connection: whatever this one carries
                    # (a session made read-only, a half-done COPY, a dead socket the
                    # driver has not noticed) cannot make every retry fail.
                    with contextlib.suppress(Exception):
                        conn.invalidate()
                raise
            finally:
                if conn is not None:
                    conn.close()
            self.written += len(batch)
            self._last_flush = self._clock()
            self.failing_since, self.failures = None, 0
            return len(batch)

    def _failed(self, exc: BaseException) -> None:
        now = self._clock()
        if self.failing_since is None:
            self.failing_since = now
        self.failures += 1
        self.failed_flushes += 1
        self.last_error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[
            :500
        ]
        delay = min(self.retry_max, self.retry_base * 2 ** min(self.failures - 1, 30))
        self._retry_at = now + delay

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
