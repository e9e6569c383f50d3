"""A learner that lives in its own worker process, behind the learner interface.

Threads keep learner work off the event loop, but Python code holds the GIL: several
sessions with a heavy learner (ROGER: a particle filter of GP experts, milliseconds of
mostly-Python work per tick) share one core between them and slow each other down.
:class:`ProcessLearner` moves one session's learner into a child process and forwards the
calls the loop makes over a pipe, so sessions run on separate cores.

Protocol (pickled tuples over a :func:`multiprocessing.Pipe`): the child first sends
``("ready", …)`` once its learner is loaded (the constructor waits for it, up to
:data:`READY_TIMEOUT`); then ``("predict", x)`` →
``("ok", (y, conf), errors, last_error)``; ``("update", x, y)`` has no reply (the pipe
keeps the order, so the next ``predict`` sees the update); ``("save",)`` → the
``Learner.save`` bytes; ``("introspect",)`` → the dict; ``("stop",)`` ends the child. Every
reply carries the number of failed updates and the last failure's text: an update that
raised makes the next ``predict`` (or ``introspect``) raise :class:`LearnerUpdateError` in
the parent, so a broken learner ends its session instead of silently learning nothing;
``save`` still answers (the state as the failed update left it). The learner travels to the
child as ``Learner.save`` bytes (no pickled learner objects). The child is started with the
``spawn`` method (:data:`START_METHOD`): the server process has threads, which ``fork``
must not copy.

One tick, one round trip. The loop's tick (:meth:`~backend.loop.DoggedLoop.tick`) makes the
same calls on this proxy as on a learner in the server process: ``predict`` is the one
round trip, and the ``update`` that follows it is sent without waiting (the worker learns
while the server steps the platform and publishes the frame; the next ``predict`` queues
behind it on the pipe). Introspection once a second is a second round trip in that tick.

Signals. The worker ignores SIGINT and SIGTERM (blocked while it starts, so one sent during
its start-up waits and is then discarded). A signal meant for the server reaches every
process of its group or cgroup (Ctrl-C in a terminal, ``timeout``, systemd), and the worker
must outlive it: the server's graceful drain snapshots the learner through this pipe before
it stops the worker. The worker ends on ``stop``, when its pipe closes (the server exited or
died: the next ``recv`` sees end-of-file), or by SIGKILL, which :meth:`ProcessLearner.close`
uses when ``stop`` is not answered in time. At interpreter exit the parent closes the pipes
of workers still open (before :mod:`multiprocessing` joins its children), so none is left
waiting.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import multiprocessing as mp
import signal
import threading
import time
import weakref
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from backend.learners.base import Learner, LearnerConfig, LearnerHandle
from backend.sessions.consolidation import (
    BackgroundConsolidation,
    ConsolidationSlots,
    ConsolidationState,
)
from backend.sessions.snapshot import learner_from_bytes, learner_to_bytes

log = logging.getLogger(__name__)
STOP_TIMEOUT = 5.0
READY_TIMEOUT = 60.0
"""Longest wait for a new worker to import its modules and load the learner."""
IDLE_POLL_S = 0.05
"""While a consolidation job runs: how long the worker waits for a request before it looks
for the job's result again (once the result is in, it replays between requests at once)."""
START_METHOD = "spawn"  # multiprocessing start method of the workers (see module docstring)
_IGNORED_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_OPEN: weakref.WeakSet[ProcessLearner] = weakref.WeakSet()  # workers whose pipe is open
_atexit_registered = False


class LearnerProcessError(RuntimeError):
    """The worker process died or answered with an error."""


class LearnerUpdateError(LearnerProcessError):
    """An update failed inside the worker (reported at the next ``predict``)."""


def _serve(conn: Connection, snapshot: bytes) -> None:  # pragma: no cover - child process
    # Signals for the server's process group are not for us (module docstring). They were
    # blocked from the start (inherited mask); now ignored, then unblocked.
    for sig in _IGNORED_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _IGNORED_SIGNALS)
    learner = learner_from_bytes(snapshot)
    background = BackgroundConsolidation()
    update_errors = 0
    last_error: str | None = None
    conn.send(("ready", None, 0, None, background.state))
    while True:
        try:
            # While a consolidation runs, the idle turns between requests catch it up.
            while background.running and not conn.poll(
                0 if background.catching_up else IDLE_POLL_S
            ):
                swapped = background.step()
                if swapped is not None:
                    learner = swapped
            msg = conn.recv()
        except (EOFError, OSError):
            background.cancel()
            return
        op = msg[0]
        try:
            if op == "update":
                try:
                    learner.update(msg[1], msg[2])
                    background.record(msg[1], msg[2])
                except Exception as exc:
                    update_errors += 1
                    last_error = f"{type(exc).__name__}: {exc}"
                    logging.getLogger(__name__).exception("learner update failed")
                continue
            if op == "consolidate":  # no reply: the state rides on the next one
                background.start(learner)
                continue
            if op == "predict":
                y, conf = learner.predict(msg[1])
                background.observe(msg[1])
                reply: Any = (np.asarray(y), float(conf))
            elif op == "save":
                reply = learner_to_bytes(learner)
            elif op == "introspect":
                reply = learner.introspect()
                if learner.consolidates:
                    reply["consolidation"] = background.state.to_dict()
            elif op == "stop":
                background.cancel()
                conn.send(("ok", None, update_errors, last_error, background.state))
                return
            else:
                conn.send(
                    (
                        "error",
                        f"unknown operation {op!r}",
                        update_errors,
                        last_error,
                        background.state,
                    )
                )
                continue
            conn.send(("ok", reply, update_errors, last_error, background.state))
        except Exception as exc:
            conn.send(
                (
                    "error",
                    f"{type(exc).__name__}: {exc}",
                    update_errors,
                    last_error,
                    background.state,
                )
            )


def _close_open_pipes() -> None:
    # Runs before multiprocessing's own exit handler (atexit is LIFO), which would
    # otherwise join workers that ignore its SIGTERM and wait on a pipe still open.
    for learner in list(_OPEN):
        with contextlib.suppress(Exception):
            learner._conn.close()


class ProcessLearner(LearnerHandle):
    """Proxy for a learner running in a child process (see module docstring).

    Parameters
    ----------
    learner
        The learner to move (it is copied through ``Learner.save``; the original is not
        used afterwards).

    Notes
    -----
    A :class:`~backend.learners.base.LearnerHandle` whose abilities are those of a worker
    process: ``in_own_process``, ``pid``, ``alive``, ``exitcode``, ``close``, ``kill``.
    Calls are serialised by a lock (one request in flight).
    """

    in_own_process = True

    def __init__(self, learner: Learner, consolidation: ConsolidationSlots | None = None) -> None:
        self.kind = learner.kind  # type: ignore[misc]  # per instance: the proxied kind
        self.temporal = learner.temporal  # type: ignore[misc]  # per instance, as kind
        self.consolidates = learner.consolidates
        on = consolidation is not None and consolidation.every > 0 and learner.consolidates
        self._slots = consolidation if on else None
        self._since_consolidation = 0  # updates sent since the last request
        self._last_update = 0.0  # time.monotonic() of the last update sent
        self._holding_slot = False
        self.consolidation_state = ConsolidationState()
        self.config: LearnerConfig = learner.config
        self.in_dim = learner.in_dim
        self.out_dim = learner.out_dim
        self.n_seen_ = learner.n_seen_
        self.update_errors = 0
        self.last_update_error: str | None = None
        self._lock = threading.Lock()
        ctx = mp.get_context(START_METHOD)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(child, learner_to_bytes(learner)),
            name=f"rgame-learner-{learner.kind}",
            daemon=True,
        )
        # Blocked in this thread while the child starts: it inherits the mask, so a signal
        # sent to the group before it could ignore it waits instead of killing it.
        # (The resource tracker first: starting it unblocks these signals in this thread.)
        resource_tracker.ensure_running()
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _IGNORED_SIGNALS)
        try:
            self._proc.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        child.close()
        # Wait here, in session creation, for the spawned worker to import numpy and the
        # learners (seconds on a loaded machine): otherwise the session's first ticks stall
        # on the first predict while its clients already watch a frozen game.
        try:
            ready = self._conn.poll(READY_TIMEOUT) and self._conn.recv()[0] == "ready"
        except (EOFError, OSError):
            ready = False
        if not ready:
            self._proc.kill()
            self._proc.join(1.0)
            self._conn.close()
            raise LearnerProcessError(
                f"learner process did not start within {READY_TIMEOUT:.0f} s "
                f"(exit code {self._proc.exitcode})"
            )
        global _atexit_registered
        if not _atexit_registered:  # after multiprocessing registered its own handler
            atexit.register(_close_open_pipes)
            _atexit_registered = True
        _OPEN.add(self)

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def exitcode(self) -> int | None:
        """The worker's exit code once it has ended (negative: killed by that signal)."""
        return self._proc.exitcode

    def _gone(self, exc: BaseException) -> LearnerProcessError:
        self._proc.join(1.0)  # reap it, so the exit code is known
        return LearnerProcessError(f"learner process is gone (exit code {self._proc.exitcode})")

    def _call(self, *msg: Any, report_update_errors: bool = False) -> Any:
        with self._lock:
            try:
                self._conn.send(msg)
                status, value, errors, last_error, consolidation = self._conn.recv()
            except (EOFError, OSError, BrokenPipeError) as exc:
                raise self._gone(exc) from exc
            if consolidation != self.consolidation_state:
                self._log_consolidation(self.consolidation_state, consolidation)
            self.consolidation_state = consolidation
            if self._holding_slot and not consolidation.running:
                self._give_back_slot()
        failed = errors > self.update_errors
        self.n_seen_ -= errors - self.update_errors  # counted when sent; they did not take
        self.update_errors, self.last_update_error = errors, last_error
        if status != "ok":
            raise LearnerProcessError(value)
        if failed and report_update_errors:
            raise LearnerUpdateError(f"learner update failed: {last_error}")
        return value

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        xv = Learner._check(x, self.in_dim, "x")  # same validation, before anything is sent
        if self._idle_since_teaching():
            with self._lock:
                try:
                    self._request_consolidation()
                except (OSError, BrokenPipeError) as exc:
                    raise self._gone(exc) from exc
        y, conf = self._call("predict", xv, report_update_errors=True)
        return y, conf

    def update(self, x: np.ndarray, y: np.ndarray) -> None:
        xv = Learner._check(x, self.in_dim, "x")
        yv = Learner._check(y, self.out_dim, "y")
        with self._lock:
            try:
                self._conn.send(("update", xv, yv))
                self._since_consolidation += 1
                self._last_update = time.monotonic()
                if self._slots is not None and self._since_consolidation >= self._slots.every:
                    self._request_consolidation()
            except (OSError, BrokenPipeError) as exc:
                raise self._gone(exc) from exc
        self.n_seen_ += 1

    def _idle_since_teaching(self) -> bool:
        # The teacher let go a while ago and taught something since the last request.
        slots = self._slots
        return (
            slots is not None
            and slots.idle_seconds > 0
            and not self._holding_slot
            and self._since_consolidation >= slots.idle_min_pairs
            and time.monotonic() - self._last_update >= slots.idle_seconds
        )

    def _log_consolidation(self, before: ConsolidationState, now: ConsolidationState) -> None:
        # The server's log is where an operator sees the jobs (the worker logs nowhere).
        pid = self._proc.pid
        if now.running and not before.running:
            log.info("learner process %s: consolidation started", pid)
        if now.done > before.done:
            last = now.last or {}
            log.info(
                "learner process %s: consolidation %d swapped in: experts %s -> %s, "
                "%s splits, %s points moved, %s s, %s updates replayed",
                pid,
                now.done,
                last.get("experts_before"),
                last.get("experts_after"),
                last.get("splits"),
                last.get("moved"),
                last.get("seconds"),
                last.get("replayed"),
            )
        if now.failed > before.failed:
            log.warning("learner process %s: consolidation failed (%d so far)", pid, now.failed)
        if now.skipped > before.skipped == 0:  # once: it asks again every few hundred pairs
            log.info(
                "learner process %s: consolidation skipped: the learner cannot consolidate "
                "now (e.g. it has learned more points than its window holds)",
                pid,
            )

    def _request_consolidation(self) -> None:
        # If a server-wide slot is free (else at the next chance): the worker starts a
        # background job; its state rides on the following replies.
        if self._slots is None or self._holding_slot or not self._slots.try_take():
            return
        self._holding_slot = True
        self._since_consolidation = 0
        self._conn.send(("consolidate",))

    def _give_back_slot(self) -> None:
        if self._holding_slot and self._slots is not None:
            self._holding_slot = False
            self._slots.give_back()

    def snapshot(self) -> bytes:
        """The learner's ``Learner.save`` bytes."""
        return self._call("save")

    def save(self, path: str | Path) -> None:
        Path(path).write_bytes(self.snapshot())

    def introspect(self) -> dict[str, Any]:
        return self._call("introspect", report_update_errors=True)

    def kill(self) -> None:
        """SIGKILL the worker at once (a call blocked on it then fails); ``close`` after."""
        with contextlib.suppress(Exception):
            self._proc.kill()
        self._proc.join(STOP_TIMEOUT)
        self._give_back_slot()

    def close(self) -> None:
        """Stop the child: ``stop``, then SIGKILL (it ignores SIGTERM) if it does not end."""
        if self._proc.is_alive():
            with contextlib.suppress(LearnerProcessError):
                self._call("stop")
            self._proc.join(STOP_TIMEOUT)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(STOP_TIMEOUT)
        self._conn.close()
        self._give_back_slot()
        _OPEN.discard(self)
