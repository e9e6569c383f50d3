"""Batched writer of the per-tick log (``samples`` table).

The session's event loop calls :meth:`SampleWriter.add` once per tick (cheap, ≈ 5 µs: the
tick is copied into the buffer's preallocated column blocks — vectors as float32 into one
array, numbers into a structured array, JSON fields as text; see
:mod:`backend.storage.sample_batch` — under a lock); a worker thread calls
:meth:`SampleWriter.flush` when :meth:`SampleWriter.due` says so (``batch_size`` rows
pending or ``flush_interval`` seconds since the last flush), and :meth:`SampleWriter.close`
at disconnect or shutdown. A flush is one transaction over whole blocks: on SQLite one
prepared INSERT run by the driver's ``executemany``; on PostgreSQL (psycopg 3) one binary
``COPY`` straight into ``samples``, its payload built by numpy, or — for a retry, or a batch
holding rows already stored — a ``COPY`` into a per-connection temporary staging table and
one ``INSERT … SELECT … ORDER BY … ON CONFLICT DO NOTHING`` (tick order kept); elsewhere
SQLAlchemy Core executemany (``method="core"``, also the benchmarks' baseline). With
``process=True`` (the service's default) the SQLite INSERTs run in a dedicated writer
process fed whole blocks (:mod:`backend.storage.sqlite_process`), off this process's GIL.

Durability: a row is *acknowledged* when the flush that carried it returns. A flush that
fails puts its rows back at the head of the buffer, in order, and re-raises, so nothing is
dropped and the next flush retries them. Retries are idempotent: rows are inserted with
``ON CONFLICT (session_id, tick) DO NOTHING`` (SQLite; on PostgreSQL, whose ``samples``
is partitioned by ``wall_time``, ``(session_id, tick, wall_time)``: a buffered row keeps
its ``wall_time``, so a retry carries the same one; the first attempt's plain COPY cannot
skip rows, so every retry takes the staging path, and so does a first attempt the unique
key refuses), so a batch whose commit reached the database before the error was reported
is not written twice — each tick is stored exactly once. A process killed outright loses
what is buffered: at most ``batch_size`` rows, or ``flush_interval`` seconds of them, plus
the flush in flight.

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
reconnects, which is where the flag lives). The buffer's memory is its blocks': about 650
bytes a held row (:meth:`SampleWriter.buffered_bytes`).
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
import psycopg
from sqlalchemy import Connection, Engine, Insert, event, insert
from sqlalchemy import exc as sa_exc
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import ExceptionContext

from backend.core.config import Settings
from backend.storage.models import SampleRecord, sample_key
from backend.storage.sample_batch import (
    COLUMNS,
    COPY_COLUMNS,
    COPY_HEADER,
    COPY_TRAILER,
    JSON_COLUMNS,
    PG_TYPES,
    SampleBatch,
    json_text,
)
from backend.storage.sqlite_process import SqliteProcess, WriterProcessError

__all__ = [
    "COLUMNS",
    "JSON_COLUMNS",
    "METHODS",
    "LoggedTick",
    "SampleWriter",
    "WriterClosedError",
    "discard_connections_on_outage",
    "encode_row",
    "is_transient",
    "sample_row",
]

# The writer's defaults are the service settings' (one source: backend/core/config.py).
_DEFAULTS = Settings.model_fields

Row = tuple[Any, ...]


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


def encode_row(sample: LoggedTick, session_id: int, episode_id: int | None = None) -> Row:
    """One tick as a ``samples`` row in :data:`COLUMNS` order: vectors as float32 bytes,
    ``sim_state`` / ``info`` as JSON text (what the database stores), plain Python scalars
    — exactly what the writer's buffer (:class:`~backend.storage.sample_batch.SampleBatch`)
    stores for it.

    Raises
    ------
    ValueError
        If a vector is not finite or 1-D, or the JSON fields are not serialisable.
    """
    batch = SampleBatch(1)
    batch.append(sample, session_id, episode_id, *_json_fields(sample))
    return batch.rows()[0]


def _json_fields(sample: LoggedTick) -> tuple[str | None, str | None]:
    state, info = sample.sim_state, sample.info
    try:
        return (
            None if state is None else json_text(state),
            None if info is None else json_text(info),
        )
    except ValueError as exc:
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
_STAGE = "rgame_samples_stage2"
_BLOCK_ROWS = 1024  # rows per buffer block (SampleBatch)
_EAGER_ROWS = 2048  # due_again(): the least rows of a flush run without waiting for the poll
_SPARE_BLOCKS = 4  # emptied blocks kept for reuse, so a steady stream allocates nothing
_UNIQUE_VIOLATION = "23505"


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
        ``"copy"`` (PostgreSQL with psycopg 3: binary ``COPY`` straight into ``samples``;
        a retry, or a batch that turns out to hold rows already stored, goes through a
        temporary staging table and ``INSERT … SELECT … ON CONFLICT DO NOTHING`` in tick
        order) or ``"core"`` (SQLAlchemy Core executemany of dicts; any database, and the
        benchmarks' baseline).
    max_pending, max_backlog_seconds
        The bound of :attr:`held`: this many rows waiting, or flushes failing for this long.
    retry_base, retry_max
        Back-off after a failed flush: the n-th consecutive failure makes :meth:`due` wait
        ``min(retry_max, retry_base · 2**(n-1))`` seconds.
    process
        With the ``"sqlite"`` method on a database file: run the flushes' INSERTs in a
        dedicated writer process (:mod:`backend.storage.sqlite_process`, started with the
        writer, restarted after it died), which gets whole blocks, so the row binding and
        B-tree work run on another core outside this process's GIL; same transaction,
        rows and acknowledgement. Ignored for other methods and in-memory databases. The service
        sets it (``write_sqlite_process``); engine events (``checkout``,
        ``before_cursor_execute``) do not see the process's connection.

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
        process: bool = False,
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
        self._blocks: list[SampleBatch] = []  # oldest first; add() fills the last one
        self._spare: list[SampleBatch] = []
        self._n = 0  # rows in _blocks
        self._in_flight = 0  # rows a flush has taken out of _blocks and not yet stored
        self._lock = threading.Lock()  # guards _blocks, _spare, _n and _closed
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
        key = ", ".join(sample_key(engine.dialect.name))
        conflict = f"ON CONFLICT ({key}) DO NOTHING"
        cols = ", ".join(COLUMNS)
        marks = ", ".join("?" * len(COLUMNS))
        self._sqlite_sql = f"INSERT INTO samples ({cols}) VALUES ({marks}) {conflict}"
        table = SampleRecord.__table__
        copy_cols = ", ".join(COPY_COLUMNS)
        types = ", ".join(
            f"{c} {table.c[c].type.compile(dialect=engine.dialect)}" for c in COPY_COLUMNS
        )
        if self.method == "copy":
            _check_copy_types(engine)
        self._copy_sql = f"COPY samples ({copy_cols}) FROM STDIN (FORMAT binary)"
        # Per connection, emptied by every commit (and gone with a rollback); ``n`` numbers
        # the rows in COPY order, so the INSERT keeps the tick order.
        self._stage_ddl = (
            f"CREATE TEMPORARY TABLE IF NOT EXISTS {_STAGE} (n bigserial, {types}) "
            "ON COMMIT DELETE ROWS"
        )
        self._stage_copy_sql = f"COPY {_STAGE} ({copy_cols}) FROM STDIN (FORMAT binary)"
        self._stage_insert = (
            f"INSERT INTO samples ({copy_cols}) SELECT {copy_cols} FROM {_STAGE} "
            f"ORDER BY n {conflict}"
        )
        # After a failed flush the rows may be stored already (the commit got through, its
        # acknowledgement did not): the retry goes through the staging table.
        self._retrying = False
        self._text_items: dict[str, bytes] = {}  # encoded source / sim_version strings
        self._process: SqliteProcess | None = None
        db = engine.url.database or ""
        # (a "file:" URI may carry options the writer process would not apply)
        if (
            process
            and self.method == "sqlite"
            and not self._in_memory
            and db
            and not db.startswith("file:")
        ):
            self._process = SqliteProcess(
                os.path.abspath(db), self._sqlite_sql, busy_ms=_busy_ms(engine)
            )
            self._process.start()  # it imports while the service starts up

    @property
    def eager(self) -> bool:
        """Flushes run in the writer process: one costs this process little (it pickles
        blocks and waits with the GIL released), so a flush loop should not leave the
        process idle for a whole poll while rows wait (:meth:`due_again`)."""
        return self._process is not None

    def due_again(self) -> bool:
        """After a flush: whether to run the next one at once instead of after the flush
        loop's poll — with the writer process (:attr:`eager`), when :data:`_EAGER_ROWS`
        rows already wait (smaller transactions cost more per row: each commit rewrites
        the hot index pages into the WAL)."""
        return self.eager and self._n >= _EAGER_ROWS and self.due()

    def wait_ready(self) -> None:
        """Block until the writer process (if any) has started and opened the database
        (benchmarks: so its start-up is not timed; the service never waits for it).

        Raises
        ------
        WriterProcessError
            It died on the way (the next flush starts another).
        """
        if self._process is not None:
            self._process.wait_ready()

    @property
    def in_process(self) -> bool:
        """Whether flushes run in this process (False: in the SQLite writer process)."""
        return self._process is None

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
        return self._n

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def failing(self) -> bool:
        """The last flush failed (and none has succeeded since)."""
        return self.failing_since is not None

    @property
    def held(self) -> bool:
        """The buffer is at its bound: ``max_pending`` rows wait (counting those of a flush
        in flight, which go back to the buffer if it fails: a producer that resumed during
        a failing flush would grow the buffer past its bound), or flushes have failed for
        ``max_backlog_seconds``. Producers should stop adding until it clears (the next
        successful flush clears it). Cheap: read once per session tick."""
        if self._n + self._in_flight >= self.max_pending:  # int reads: atomic under the GIL
            return True
        since = self.failing_since
        return since is not None and self._clock() - since >= self.max_backlog_seconds

    def buffered_bytes(self) -> int:
        """Memory the buffer holds (its blocks' arrays, spares included, and JSON text):
        bounded by :attr:`max_pending` rows, since producers stop at :attr:`held`."""
        with self._lock:
            return sum(b.nbytes() for b in (*self._blocks, *self._spare))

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

    def _new_block(self) -> SampleBatch:
        # Under _lock: a block for add() to fill, a spare one if there is one.
        b = self._spare.pop() if self._spare else SampleBatch(_BLOCK_ROWS)
        self._blocks.append(b)
        return b

    def add(self, sample: LoggedTick, *, session_id: int, episode_id: int | None = None) -> bool:
        """Buffer one tick (≈ 5 µs: its JSON fields encoded, its vectors and numbers
        copied into the buffer's arrays). Returns :meth:`due` (whether the caller should
        flush now).

        Raises
        ------
        ValueError
            If the sample cannot be stored (nothing is buffered).
        WriterClosedError
            After :meth:`close`.
        """
        # Serialised now, outside the lock: the buffer holds an immutable copy, and a value
        # that cannot be stored fails here instead of poisoning a whole batch at flush time.
        state, info = _json_fields(sample)
        with self._lock:
            if self._closed:
                raise WriterClosedError("the writer is closed")
            blocks = self._blocks
            b = blocks[-1] if blocks else None
            if b is None or b.n >= b.capacity:
                b = self._new_block()
            b.append(sample, session_id, episode_id, state, info)
            self._n += 1
            n = self._n
        if n >= self.batch_size:
            return True
        return self._clock() - self._last_flush >= self.flush_interval

    def due(self) -> bool:
        """True when ``batch_size`` rows are pending or the interval has passed; after a
        failed flush, not before its back-off delay is over."""
        n = self._n
        now = self._clock()
        if n == 0 or (self.failing_since is not None and now < self._retry_at):
            return False
        return n >= self.batch_size or now - self._last_flush >= self.flush_interval

    def _copy(self, conn: Connection, sql: str, blocks: list[SampleBatch]) -> None:
        raw = conn.connection.driver_connection
        try:
            with raw.cursor() as cur:  # type: ignore[union-attr]
                if sql is self._stage_copy_sql and not conn.info.get(_STAGE):
                    cur.execute(self._stage_ddl)
                with cur.copy(sql) as copy:
                    copy.write(COPY_HEADER)
                    for b in blocks:
                        copy.write(b.copy_binary(self._text_items))
                    copy.write(COPY_TRAILER)
        except psycopg.Error as exc:
            # Wrapped as SQLAlchemy wraps what it runs (OperationalError, IntegrityError,
            # ...), so is_transient() and the callers see one kind of error.
            raise sa_exc.DBAPIError.instance(sql, None, exc, psycopg.Error) from exc

    def _write(self, conn: Connection, blocks: list[SampleBatch], safe: bool) -> None:
        if self.method == "sqlite":
            rows = [r for b in blocks for r in b.sqlite_rows()]
            conn.exec_driver_sql(self._sqlite_sql, rows)
        elif self.method == "copy":
            if safe:
                self._copy(conn, self._stage_copy_sql, blocks)
                # Through SQLAlchemy, so errors are wrapped as for "core".
                conn.exec_driver_sql(self._stage_insert)
            else:
                self._copy(conn, self._copy_sql, blocks)
        else:
            conn.execute(self._stmt, [_row_dict(r) for b in blocks for r in b.rows()])

    def _attempt_process(self, proc: SqliteProcess, blocks: list[SampleBatch]) -> None:
        sql = self._sqlite_sql
        try:
            proc.write([b.state() for b in blocks])
        except sqlite3.Error as exc:
            # Wrapped as SQLAlchemy wraps what the in-process path runs (OperationalError,
            # IntegrityError, ...), so is_transient() and the callers see the same errors.
            raise sa_exc.DBAPIError.instance(sql, None, exc, sqlite3.Error) from exc
        except WriterProcessError as exc:
            raise sa_exc.OperationalError(sql, None, exc) from exc

    def _attempt(self, blocks: list[SampleBatch], safe: bool) -> None:
        if self._process is not None:
            self._attempt_process(self._process, blocks)
            return
        conn: Connection | None = None
        try:
            conn = self.engine.connect()
            with conn.begin():
                self._write(conn, blocks, safe)
            if self.method == "copy" and safe:
                # Committed, so the staging table exists on this connection from now on
                # (a rollback would have removed it with everything else). conn.info is
                # the pooled DBAPI connection's: it outlives this checkout.
                conn.info[_STAGE] = True
        except BaseException:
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

    def flush(self) -> int:
        """Write every pending row in one transaction; returns how many rows were sent.

        On failure the rows go back to the buffer (ahead of any added meanwhile) and the
        exception propagates.
        """
        with self._flush_lock:
            with self._lock:
                blocks, n = [b for b in self._blocks if b.n], self._n
                self._blocks, self._n, self._in_flight = [], 0, n
            if not n:
                self._last_flush = self._clock()
                return 0
            try:
                safe = self._retrying
                try:
                    self._attempt(blocks, safe)
                except sa_exc.IntegrityError as exc:
                    # Some rows are stored already (a session's ticks sent again): the
                    # staging path skips them.
                    state = getattr(exc.orig, "sqlstate", None)
                    if safe or self.method != "copy" or state != _UNIQUE_VIOLATION:
                        raise
                    self._attempt(blocks, True)
            except BaseException as exc:
                with self._lock:
                    self._blocks[:0] = blocks
                    self._n += n
                    self._in_flight = 0
                self._retrying = True
                self._failed(exc)
                raise
            with self._lock:
                self._in_flight = 0
                for b in blocks:
                    if len(self._spare) < _SPARE_BLOCKS:
                        b.clear()
                        self._spare.append(b)
            self._retrying = False
            self.written += n
            self._last_flush = self._clock()
            self.failing_since, self.failures = None, 0
            return n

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
        if self._process is not None:
            self._process.close()

    def __enter__(self) -> SampleWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _busy_ms(engine: Engine) -> int:
    # The writer process waits for the database's lock as the engine's connections do.
    with engine.connect() as conn:
        return int(conn.exec_driver_sql("PRAGMA busy_timeout").scalar() or 0)


def _check_copy_types(engine: Engine) -> None:
    """The binary COPY encodes each column as :data:`PG_TYPES` says: refuse to start if
    the models now say otherwise (rows would be refused or, worse, misread)."""
    table = SampleRecord.__table__
    for c, want in PG_TYPES.items():
        got = table.c[c].type.compile(dialect=engine.dialect)
        if got.split("(")[0] != want.split("(")[0] or (want.endswith(")") and got != want):
            raise RuntimeError(f"samples.{c} is {got}, the binary COPY writes {want}")
