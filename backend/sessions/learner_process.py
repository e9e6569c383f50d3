"""A learner that lives in its own worker process, behind the learner interface.

Threads keep learner work off the event loop, but Python code holds the GIL: several
sessions with a heavy learner (ROGER: a particle filter of GP experts, milliseconds of
mostly-Python work per tick) share one core between them and slow each other down.
:class:`ProcessLearner` moves one session's learner into a child process and forwards the
calls the loop makes over a pipe, so sessions run on separate cores.

Protocol (pickled tuples over a :func:`multiprocessing.Pipe`): ``("predict", x)`` →
``("ok", (y, conf))``; ``("update", x, y)`` has no reply (the pipe keeps the order, so the
next ``predict`` sees the update; an update that fails is logged by the child and counted
in ``update_errors`` at the next reply); ``("save",)`` → the ``Learner.save`` bytes;
``("introspect",)`` → the dict; ``("stop",)`` ends the child. The learner travels to the
child as ``Learner.save`` bytes (no pickled learner objects). The child is started with the
``spawn`` method: the server process has threads, which ``fork`` must not copy.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import threading
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from backend.learners.base import Learner, LearnerConfig
from backend.sessions.snapshot import learner_from_bytes, learner_to_bytes

log = logging.getLogger(__name__)
STOP_TIMEOUT = 5.0


class LearnerProcessError(RuntimeError):
    """The worker process died or answered with an error."""


def _serve(conn: Connection, snapshot: bytes) -> None:  # pragma: no cover - child process
    learner = learner_from_bytes(snapshot)
    update_errors = 0
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        op = msg[0]
        try:
            if op == "update":
                try:
                    learner.update(msg[1], msg[2])
                except Exception:
                    update_errors += 1
                    logging.getLogger(__name__).exception("learner update failed")
                continue
            if op == "predict":
                y, conf = learner.predict(msg[1])
                conn.send(("ok", (np.asarray(y), float(conf)), update_errors))
            elif op == "save":
                conn.send(("ok", learner_to_bytes(learner), update_errors))
            elif op == "introspect":
                conn.send(("ok", learner.introspect(), update_errors))
            elif op == "stop":
                conn.send(("ok", None, update_errors))
                return
            else:
                conn.send(("error", f"unknown operation {op!r}", update_errors))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}", update_errors))


class ProcessLearner:
    """Proxy for a learner running in a child process (see module docstring).

    Parameters
    ----------
    learner
        The learner to move (it is copied through ``Learner.save``; the original is not
        used afterwards).

    Notes
    -----
    Has what the loop and the service use of a :class:`~backend.learners.base.Learner`:
    ``kind``, ``config``, ``in_dim``, ``out_dim``, ``n_seen_``, ``predict``, ``update``,
    ``save``, ``introspect``. Calls are serialised by a lock (one request in flight).
    """

    def __init__(self, learner: Learner) -> None:
        self.kind = learner.kind
        self.config: LearnerConfig = learner.config
        self.in_dim = learner.in_dim
        self.out_dim = learner.out_dim
        self.n_seen_ = learner.n_seen_
        self.update_errors = 0
        self._lock = threading.Lock()
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, learner_to_bytes(learner)),
            name=f"rgame-learner-{learner.kind}",
            daemon=True,
        )
        self._proc.start()
        child.close()

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def _call(self, *msg: Any) -> Any:
        with self._lock:
            try:
                self._conn.send(msg)
                status, value, errors = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                raise LearnerProcessError(f"learner process is gone: {exc}") from exc
        self.update_errors = errors
        if status != "ok":
            raise LearnerProcessError(value)
        return value

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        xv = Learner._check(x, self.in_dim, "x")  # same validation, before anything is sent
        y, conf = self._call("predict", xv)
        return y, conf

    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        xv = Learner._check(x, self.in_dim, "x")
        yv = Learner._check(y, self.out_dim, "y")
        with self._lock:
            try:
                self._conn.send(("update", xv, yv))
            except (OSError, BrokenPipeError) as exc:
                raise LearnerProcessError(f"learner process is gone: {exc}") from exc
        self.n_seen_ += 1

    def snapshot(self) -> bytes:
        """The learner's ``Learner.save`` bytes."""
        return self._call("save")

    def save(self, path: str | Path) -> None:
        Path(path).write_bytes(self.snapshot())

    def introspect(self) -> dict[str, Any]:
        return self._call("introspect")

    def close(self) -> None:
        """Stop the child (politely, then by force)."""
        if self._proc.is_alive():
            with contextlib.suppress(LearnerProcessError):
                self._call("stop")
            self._proc.join(STOP_TIMEOUT)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(STOP_TIMEOUT)
        self._conn.close()
