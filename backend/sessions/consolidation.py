"""A live learner's consolidation step, run in the background of its worker process.

A learner that declares ``consolidates`` (the temporal ROGER with a ``consolidation``
setting) has a batch step, :meth:`~backend.learners.base.Learner.consolidate`, that
reorganises what it learned: seconds of CPU, far beyond a 33 ms tick. In a live session it
runs beside the session, never in its ticks:

* **When.** The parent side (:class:`~backend.sessions.learner_process.ProcessLearner`)
  asks for one after every ``every`` demonstrated pairs, and when the teacher lets go
  (``idle_seconds`` without a pair, after at least ``idle_min_pairs`` new ones: what was
  taught last gets consolidated before the robot plays on its own), if one of the server's
  :class:`ConsolidationSlots` is free (a server-wide cap: each run takes a core for
  seconds, and the sessions' ticks come first); while the slots are taken it asks again at
  each update. The slot is given back when a reply says the job has ended, or when the
  worker stops.
* **Where.** The worker copies its learner (``save`` bytes) into a job process of its own
  (:class:`BackgroundConsolidation`, :func:`job_main`, at a lower CPU priority) and goes on serving
  the session: predictions and updates reach the live learner as before, and every update
  is also kept in a backlog.
* **The swap.** When the job sends back the consolidated learner, the worker replays the
  backlog onto it between requests (a few updates at a time, so no tick waits for the
  whole backlog), then the last :data:`RELOCALISE_INPUTS` perceptions it was asked to
  predict from (a learner that tracks its place in the task, as the temporal ROGER's
  belief over its active expert does, finds it again: the copy's belief is as old as the
  job, and the consolidation renames experts), and then serves from it. No pair is lost
  and none is learned twice; the session never waits.
* **Nothing to do.** A learner that cannot consolidate now
  (:meth:`~backend.learners.base.Learner.consolidation_ready` is false: the temporal ROGER
  once the session has learned more points than its window holds) starts no job and is not
  copied; the request counts as ``skipped`` and the slot is given back at the next reply.
* **Failures.** A job that fails or dies is counted and logged; the live learner goes on
  as it was. A backlog that outgrows :data:`MAX_BACKLOG` (a job slower than the session's
  stream by far) abandons the job.

The state travels with every reply of the worker (:class:`ConsolidationState`), so the
parent knows when a job ended (and frees its slot) without a round trip of its own.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import subprocess
import sys
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.sessions.snapshot import learner_from_bytes, learner_to_bytes

log = logging.getLogger(__name__)

MAX_BACKLOG = 20_000
"""Updates kept for the replay while a job runs (11 minutes at 30 Hz); beyond it the job is
abandoned."""
REPLAY_PER_STEP = 2
"""Backlog updates replayed per idle turn of the worker's loop (each ~1 ms: a request that
arrives meanwhile waits for at most this many)."""
RELOCALISE_INPUTS = 30
"""Recent perceptions (a second at 30 Hz) predicted from on the consolidated learner before
it serves, so that its belief follows the session's last second, not the job's start."""
JOB_NICE = 10
"""How much lower the job's CPU priority is than the worker's."""


@dataclass(frozen=True, slots=True)
class ConsolidationState:
    """What the worker tells the parent about its consolidations, with every reply.

    Attributes
    ----------
    running : bool
        A job is running or its result is being caught up.
    done, failed : int
        Jobs swapped in, and jobs that failed or were abandoned.
    skipped : int
        Requests that started no job because the learner could not consolidate then
        (:meth:`~backend.learners.base.Learner.consolidation_ready`: e.g. it has learned
        more points than its window holds).
    last : dict or None
        The last swapped-in job's report (``Learner.consolidate``), with ``replayed``: the
        updates caught up after it.
    """

    running: bool = False
    done: int = 0
    failed: int = 0
    last: dict[str, Any] | None = None
    skipped: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "running": self.running,
            "done": self.done,
            "failed": self.failed,
            "skipped": self.skipped,
            "last": self.last,
        }


class ConsolidationSlots:
    """The server-wide cap on consolidations running at once, and how often to ask.

    Parameters
    ----------
    every
        Demonstrated pairs between a session's requests (0: never consolidate).
    concurrent
        Jobs at most at once over the server.
    idle_seconds
        Also ask when the teacher has not demonstrated for this long and taught at least
        ``idle_min_pairs`` pairs since the last request (0: only every ``every``): what
        was taught last is consolidated when the teacher lets go.
    idle_min_pairs
        See ``idle_seconds``.
    """

    def __init__(
        self,
        every: int,
        concurrent: int = 1,
        idle_seconds: float = 0.0,
        idle_min_pairs: int = 30,
    ) -> None:
        if every < 0 or concurrent < 1 or idle_seconds < 0 or idle_min_pairs < 1:
            raise ValueError(
                "need every >= 0, concurrent >= 1, idle_seconds >= 0 and idle_min_pairs >= 1"
            )
        self.every = int(every)
        self.concurrent = int(concurrent)
        self.idle_seconds = float(idle_seconds)
        self.idle_min_pairs = int(idle_min_pairs)
        self._sem = threading.BoundedSemaphore(self.concurrent)

    def try_take(self) -> bool:
        """Take a slot if one is free (never waits)."""
        return self._sem.acquire(blocking=False)

    def give_back(self) -> None:
        self._sem.release()


def job_main() -> int:  # pragma: no cover - the job process
    """The job process: a learner's ``save`` bytes on stdin; on stdout the report's JSON
    length (8 bytes, big-endian), the report and the consolidated learner's bytes."""
    with contextlib.suppress(OSError):
        os.nice(JOB_NICE)
    learner = learner_from_bytes(sys.stdin.buffer.read())
    report = json.dumps(learner.consolidate()).encode()
    out = sys.stdout.buffer
    out.write(len(report).to_bytes(8, "big") + report + learner_to_bytes(learner))
    out.flush()
    return 0


def _job_command() -> tuple[list[str], dict[str, str]]:
    # The worker is a daemonic multiprocessing child, which may not start children of its
    # own that way: a plain subprocess, with this checkout's package on its path.
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    code = "import sys; from backend.sessions.consolidation import job_main; sys.exit(job_main())"
    return [sys.executable, "-c", code], env


class BackgroundConsolidation:
    """The worker's side (module docstring): at most one job, its backlog and the swap.

    The worker's loop calls :meth:`start`, :meth:`record` for every update it applies to
    the live learner, :meth:`observe` for every input it predicts from, and :meth:`step`
    whenever it is idle, which returns the learner to
    serve from once the replay has caught up. A reader thread waits for the job's result
    and loads it (a large learner takes a while to read: never in the worker's loop).
    """

    def __init__(self) -> None:
        self.state = ConsolidationState()
        self._proc: Any = None
        self._reader: threading.Thread | None = None
        self._result: tuple[Learner | None, dict[str, Any] | None, str | None] | None = None
        self._backlog: deque[tuple[np.ndarray, np.ndarray]] = deque()
        self._recent: deque[np.ndarray] = deque(maxlen=RELOCALISE_INPUTS)
        self._fresh: Learner | None = None
        self._report: dict[str, Any] | None = None
        self._replayed = 0
        self._epoch = 0  # a result of a cancelled job is not taken
        self._lock = threading.Lock()  # _result and _epoch, between the reader and the loop

    @property
    def running(self) -> bool:
        return self.state.running

    @property
    def catching_up(self) -> bool:
        """The job's result is in (or being replayed onto): the worker's idle turns replay."""
        return self._fresh is not None or self._result is not None

    def start(self, learner: Learner) -> bool:
        """Start a job on a copy of ``learner``; False if one is running, it has no step,
        or it cannot consolidate now (counted in ``skipped``: no copy is made for a job
        that would do nothing)."""
        if self.running or not learner.consolidates:
            return False
        if not learner.consolidation_ready():
            self._set(skipped=self.state.skipped + 1)
            return False
        cmd, env = _job_command()
        proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
        )
        self._proc = proc
        with self._lock:
            self._epoch += 1
            self._result = None
        self._backlog.clear()
        self._recent.clear()
        self._replayed = 0
        self._reader = threading.Thread(
            target=self._read, args=(proc, learner_to_bytes(learner), self._epoch), daemon=True
        )
        self._reader.start()
        self._set(running=True)
        return True

    def _read(self, proc: subprocess.Popen[bytes], snapshot: bytes, epoch: int) -> None:
        result: tuple[Learner | None, dict[str, Any] | None, str | None]
        try:
            out, err = proc.communicate(snapshot)
            if proc.returncode != 0:
                tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
                raise RuntimeError(f"exit code {proc.returncode}: {tail[0]}")
            n = int.from_bytes(out[:8], "big")
            report = json.loads(out[8 : 8 + n])
            result = (learner_from_bytes(out[8 + n :]), report, None)
        except Exception as exc:
            result = (None, None, f"{type(exc).__name__}: {exc}")
        with self._lock:
            if epoch == self._epoch:
                self._result = result

    def record(self, x: np.ndarray, y: np.ndarray) -> None:
        """An update the live learner just took: replayed onto the job's result later."""
        if not self.running:
            return
        if len(self._backlog) >= MAX_BACKLOG:
            log.warning("consolidation abandoned: %d updates behind", len(self._backlog))
            self.cancel(failed=True)
            return
        self._backlog.append((x, y))

    def observe(self, x: np.ndarray) -> None:
        """An input the live learner was just asked to predict from: the last few are
        predicted from again on the job's result before it serves (:data:`RELOCALISE_INPUTS`).
        """
        if self.running:
            self._recent.append(x)

    def step(self) -> Learner | None:
        """Take the job's result once it is there and replay a few backlog updates onto
        it; the consolidated learner once it has caught up (serve from it from now on),
        else None."""
        if self._fresh is None:
            with self._lock:
                result, self._result = self._result, None
            if result is None:
                return None
            fresh, self._report, error = result
            self._proc = None
            if fresh is None:
                log.warning("consolidation failed: %s", error)
                self._fail()
                return None
            self._fresh = fresh
        fresh = self._fresh
        try:
            for _ in range(REPLAY_PER_STEP):
                if self._backlog:
                    x, y = self._backlog.popleft()
                    fresh.update(x, y)
                    self._replayed += 1
                elif self._recent:
                    fresh.predict(self._recent.popleft())
        except Exception:
            log.exception("consolidation replay failed")
            self._fresh = None
            self._fail()
            return None
        if self._backlog or self._recent:
            return None
        self._fresh = None
        last = {**(self._report or {}), "replayed": self._replayed}
        self._set(running=False, done=self.state.done + 1, last=last)
        return fresh

    def cancel(self, failed: bool = False) -> None:
        """Stop a running job (the worker stops, or the job fell too far behind)."""
        with self._lock:
            self._epoch += 1
            self._result = None
        if self._proc is not None:
            with contextlib.suppress(Exception):
                self._proc.kill()
            self._proc = None
        self._fresh = None
        self._backlog.clear()
        self._recent.clear()
        if failed:
            self._fail()
        elif self.running:
            self._set(running=False)

    def _fail(self) -> None:
        self._backlog.clear()
        self._recent.clear()
        self._set(running=False, failed=self.state.failed + 1)

    def _set(self, **changes: Any) -> None:
        s = self.state
        self.state = ConsolidationState(
            running=changes.get("running", s.running),
            done=changes.get("done", s.done),
            failed=changes.get("failed", s.failed),
            last=changes.get("last", s.last),
            skipped=changes.get("skipped", s.skipped),
        )


__all__ = [
    "MAX_BACKLOG",
    "RELOCALISE_INPUTS",
    "BackgroundConsolidation",
    "ConsolidationSlots",
    "ConsolidationState",
]
