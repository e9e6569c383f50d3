"""A dedicated SQLite writer process for :class:`~backend.storage.writer.SampleWriter`.

Why a process: on SQLite a flush's cost is the driver binding ~20 parameters per row and
the B-tree inserts into the table and its two indexes, ≈ 8 µs a row, and in the server's
process all of it but ``sqlite3_step`` holds the GIL the sessions tick under (and the GIL
changes hands once per row of an ``executemany``). Here the server only pickles whole
column blocks (:meth:`~backend.storage.sample_batch.SampleBatch.state`: a few numpy arrays
and lists of strings, ≈ 0.3 µs a row) down a pipe; this process rebuilds the blocks, runs
the same prepared ``INSERT … ON CONFLICT (session_id, tick) DO NOTHING`` over them in one
``BEGIN IMMEDIATE`` transaction with the durability of ``backend.core.db`` (WAL,
``synchronous=NORMAL``, the engine's busy timeout; the references to ``sessions`` and
``episodes`` checked once per transaction rather than per row, :func:`_check_references`)
and answers once it committed, so the server's rows and their acknowledgement are exactly
those of the in-process path. The parent's memory for it is one request at a time (the
flush in flight, whose rows the writer's bound already counts).

Protocol (:class:`SqliteProcess`, one request at a time): the parent writes a pickled
list of block states (:meth:`~backend.storage.sample_batch.SampleBatch.state`),
length-prefixed, on the child's stdin; the child answers
``("ok", rows, cpu)`` after the commit or ``("error", kind, message, cpu)`` after a
rollback (``kind``: the ``sqlite3`` exception class name; ``cpu``: its CPU seconds so far),
and once, when it has opened the database, ``("ready", cpu)``. End of stdin ends the
child, so it never outlives its server. A child that died or a broken pipe is reported
as a transient :class:`WriterProcessError` and the next request starts a new child: the
rows stay in the writer's buffer and the retry's ``ON CONFLICT DO NOTHING`` skips any the
dead child had committed.

Run as ``python -m backend.storage.sqlite_process DATABASE BUSY_MS INSERT_SQL`` (by
:class:`SqliteProcess` only).
"""

from __future__ import annotations

import gc
import os
import pickle
import sqlite3
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, BinaryIO

_LEN = struct.Struct("<Q")
_REPO = str(Path(__file__).resolve().parents[2])  # the directory holding ``backend``


class WriterProcessError(RuntimeError):
    """The writer process died or its pipe broke (transient: the next flush starts a new
    one)."""


def _read(f: BinaryIO, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = f.read(n - len(out))
        if not chunk:
            raise EOFError
        out += chunk
    return bytes(out)


def _send(f: BinaryIO, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_LEN.pack(len(data)))
    f.write(data)
    f.flush()


def _recv(f: BinaryIO) -> Any:
    (n,) = _LEN.unpack(_read(f, _LEN.size))
    return pickle.loads(_read(f, n))


class SqliteProcess:
    """The parent's handle on a writer process for the SQLite file ``database``: started
    by :meth:`start` (without waiting for it) or the first :meth:`write`, restarted by the
    next :meth:`write` after it died. Not thread-safe (the writer's flush lock serialises
    it). :attr:`cpu_seconds`: the CPU the current child has used, as of its last answer
    (:attr:`ready_cpu_seconds` of it before it was ready: its start-up)."""

    def __init__(self, database: str, sql: str, busy_ms: int = 5000) -> None:
        self.database = database
        self.sql = sql
        self.busy_ms = int(busy_ms)
        self.proc: subprocess.Popen[bytes] | None = None
        self.started = 0  # children started so far
        self._ready = False  # the current child's "ready" has been read
        self.cpu_seconds = 0.0
        self.ready_cpu_seconds = 0.0

    def _start(self) -> subprocess.Popen[bytes]:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            p for p in (_REPO, os.environ.get("PYTHONPATH")) if p
        ), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}  # fmt: skip
        proc = subprocess.Popen(
            [sys.executable, "-m", "backend.storage.sqlite_process", self.database,
             str(self.busy_ms), self.sql],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            cwd=_REPO,
        )  # fmt: skip
        self.started += 1
        self._ready = False
        return proc

    def start(self) -> None:
        """Start the child now if none runs (it imports and opens the database while the
        caller goes on)."""
        if self.proc is None or self.proc.poll() is not None:
            self.proc = self._start()

    def wait_ready(self) -> None:
        """Start the child if none runs and wait until it has imported and opened the
        database (blocking: not on the event loop).

        Raises
        ------
        WriterProcessError
            It died on the way.
        """
        self.start()
        proc = self.proc
        assert proc is not None and proc.stdout is not None
        if self._ready:
            return
        try:
            reply = _recv(proc.stdout)
        except (OSError, EOFError, pickle.UnpicklingError, struct.error) as exc:
            self.kill()
            raise WriterProcessError(f"the SQLite writer process is gone ({exc!r})") from exc
        self._ready = True
        self.cpu_seconds = self.ready_cpu_seconds = float(reply[-1])

    def write(self, states: list[tuple[Any, ...]]) -> int:
        """Insert the blocks (their :meth:`SampleBatch.state`) in one transaction in the
        child; returns the rows sent once it committed.

        Raises
        ------
        sqlite3.Error
            What the child's ``executemany`` or commit raised (a new instance of the same
            class; the transaction was rolled back).
        WriterProcessError
            The child died or the pipe broke (it is discarded).
        """
        self.wait_ready()
        proc = self.proc
        assert proc is not None
        assert proc.stdin is not None and proc.stdout is not None
        try:
            _send(proc.stdin, states)
            reply = _recv(proc.stdout)
        except (OSError, EOFError, pickle.UnpicklingError, struct.error) as exc:
            self.kill()
            raise WriterProcessError(f"the SQLite writer process is gone ({exc!r})") from exc
        self.cpu_seconds = float(reply[-1])
        if reply[0] == "ok":
            return int(reply[1])
        _, kind, message, _cpu = reply
        cls = getattr(sqlite3, kind, None)
        if not (isinstance(cls, type) and issubclass(cls, sqlite3.Error)):
            cls = sqlite3.OperationalError
        raise cls(message)

    def kill(self) -> None:
        """Stop the child now (a flush in flight is lost to it; the rows stay buffered)."""
        proc, self.proc = self.proc, None
        if proc is not None:
            proc.kill()
            proc.wait()
            for f in (proc.stdin, proc.stdout):
                if f is not None:
                    f.close()

    def close(self) -> None:
        """End the child (end of its stdin) and wait for it."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            if proc.stdin is not None:
                proc.stdin.close()
            proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


# The references of ``samples``, checked once per transaction (see _check_references).
_REFERENCES = (("session_id", None, "sessions"), ("episode_id", "has_episode", "episodes"))
_IDS_PER_QUERY = 500  # below SQLite's oldest bound on parameters a statement (999)


def _check_references(conn: sqlite3.Connection, blocks: list[Any]) -> None:
    """What the foreign keys of ``samples`` check per row, once for the batch: every
    ``session_id`` in ``sessions``, every non-NULL ``episode_id`` in ``episodes``. Inside
    the write transaction (``BEGIN IMMEDIATE``: no other writer can delete a parent between
    this check and the INSERT), so the guarantee is the per-row foreign key's; deletes of a
    session or an episode still cascade / unlink by the foreign keys, which the deleting
    connection enforces.

    Raises
    ------
    sqlite3.IntegrityError
        As SQLite's own, naming the column and the missing ids.
    """
    import numpy as np

    for col, has, table in _REFERENCES:
        parts = [b.rec[col][b.rec[has]] if has else b.rec[col] for b in blocks]
        ids = np.unique(np.concatenate(parts)).tolist() if parts else []
        if not ids:
            continue
        found: set[int] = set()
        for k in range(0, len(ids), _IDS_PER_QUERY):
            chunk = ids[k : k + _IDS_PER_QUERY]
            marks = ",".join("?" * len(chunk))
            sql = f"SELECT id FROM {table} WHERE id IN ({marks})"
            found.update(i for (i,) in conn.execute(sql, chunk))
        if len(found) != len(ids):
            missing = sorted(set(ids) - found)[:5]
            raise sqlite3.IntegrityError(
                f"FOREIGN KEY constraint failed (samples.{col} {missing} not in {table})"
            )


def _child(database: str, busy_ms: int, sql: str) -> None:
    # The protocol owns fd 1: anything printed goes to stderr instead.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    inp = sys.stdin.buffer

    from backend.storage.sample_batch import SampleBatch

    # Nothing here makes reference cycles; a collection every 700 row tuples (scanning
    # the batch held) cost as much as building them.
    gc.disable()
    conn = sqlite3.connect(database, isolation_level=None, check_same_thread=False)
    for pragma in (
        # Checked per transaction instead of per row (_check_references): half the
        # INSERT's cost was the per-row parent lookup.
        "foreign_keys=OFF",
        f"busy_timeout={busy_ms}",
        "journal_mode=WAL",
        "synchronous=NORMAL",
    ):
        conn.execute(f"PRAGMA {pragma}")
    _send(out, ("ready", time.process_time()))
    while True:
        try:
            states = _recv(inp)
        except EOFError:
            break
        try:
            blocks = [SampleBatch.from_state(s) for s in states]
            n = sum(b.n for b in blocks)
            conn.execute("BEGIN IMMEDIATE")
            try:
                _check_references(conn, blocks)
                for b in blocks:
                    conn.executemany(sql, b.sqlite_rows())
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise
            reply: tuple[Any, ...] = ("ok", n)
        except sqlite3.Error as exc:
            reply = ("error", type(exc).__name__, str(exc))
        except Exception as exc:  # a bug: reported, not retried forever as transient
            reply = ("error", "ProgrammingError", f"{type(exc).__name__}: {exc}")
        _send(out, (*reply, time.process_time()))
    conn.close()


if __name__ == "__main__":
    _child(sys.argv[1], int(sys.argv[2]), sys.argv[3])
