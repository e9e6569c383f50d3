"""Field evaluations of saved policies, run in background threads for the admin dashboard.

A job loads the policy's learner from its snapshot, wraps it as a
:class:`~backend.loop.policy.LearnedPolicy` and runs
:func:`backend.sim.field_test.run_field_test` with a progress callback; the dashboard polls
the job for ``done / total`` and reads the per-location table when it is finished. Jobs
live in memory (a restart forgets them) and at most ``max_running`` run at once, so an
admin cannot starve the live sessions of CPU.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from backend.loop.policy import LearnedPolicy
from backend.sessions.snapshot import learner_from_bytes
from backend.sim.field_test import run_field_test
from backend.sim.task import GAMES


@dataclass
class EvaluationJob:
    """One field test of one policy; fields change as the job runs (read under the lock)."""

    id: int
    policy_id: int
    task: str
    trials_per_location: int
    locations: list[int] | None
    max_ticks: int
    seed: int
    state: str = "running"  # running, done, error
    done: int = 0
    total: int = 0
    result: dict[str, Any] | None = None
    error: str | None = None
    started_at: float = field(default_factory=time.time)
    finished_at: float | None = None
    finished: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "policy_id": self.policy_id,
            "task": self.task,
            "trials_per_location": self.trials_per_location,
            "locations": self.locations,
            "max_ticks": self.max_ticks,
            "seed": self.seed,
            "state": self.state,
            "done": self.done,
            "total": self.total,
            "progress": self.done / self.total if self.total else 0.0,
            "result": self.result,
            "error": self.error,
            "started_at": self.started_at,
            "finished_at": self.finished_at,
        }


class EvaluationRunner:
    """Starts and tracks evaluation jobs (thread-safe)."""

    def __init__(self, max_running: int = 1) -> None:
        self.max_running = max_running
        self._jobs: dict[int, EvaluationJob] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def running(self) -> int:
        with self._lock:
            return sum(j.state == "running" for j in self._jobs.values())

    def start(
        self,
        policy_id: int,
        snapshot: bytes,
        task: str,
        *,
        trials_per_location: int = 1,
        locations: Sequence[int] | None = None,
        max_ticks: int = 900,
        seed: int = 0,
    ) -> EvaluationJob:
        """Start a job; ``ValueError`` on a bad task, ``RuntimeError`` when too many run."""
        if task not in GAMES:
            raise ValueError(f"task must be one of {GAMES}, got {task!r}")
        learner = learner_from_bytes(snapshot)  # a bad snapshot fails here, before the thread
        with self._lock:
            if sum(j.state == "running" for j in self._jobs.values()) >= self.max_running:
                raise RuntimeError("an evaluation is already running; wait for it to finish")
            n_locations = 13 if locations is None else len(locations)
            job = EvaluationJob(
                id=next(self._ids),
                policy_id=policy_id,
                task=task,
                trials_per_location=trials_per_location,
                locations=None if locations is None else list(locations),
                max_ticks=max_ticks,
                seed=seed,
                total=n_locations * trials_per_location,
            )
            self._jobs[job.id] = job
        threading.Thread(
            target=self._run, args=(job, learner), name=f"evaluation-{job.id}", daemon=True
        ).start()
        return job

    def _run(self, job: EvaluationJob, learner: Any) -> None:
        def progress(done: int, total: int) -> None:
            with self._lock:
                job.done, job.total = done, total

        try:
            # Predicting does not change the learner, so every trial can share it.
            result = run_field_test(
                lambda: LearnedPolicy(learner, name=f"policy {job.policy_id}"),
                job.task,
                job.trials_per_location,
                job.seed,
                locations=job.locations,
                progress=progress,
                max_ticks=job.max_ticks,
            )
            with self._lock:
                job.result = result.to_dict()
                job.state = "done"
        except Exception as exc:  # reported to the dashboard, not raised
            with self._lock:
                job.error = f"{type(exc).__name__}: {exc}"
                job.state = "error"
        finally:
            with self._lock:
                job.finished_at = time.time()
            job.finished.set()

    def get(self, job_id: int) -> dict[str, Any] | None:
        with self._lock:
            job = self._jobs.get(job_id)
            return None if job is None else job.to_dict()

    def wait(self, job_id: int, timeout: float | None = None) -> dict[str, Any] | None:
        """Block until the job has finished (done or error) or ``timeout`` seconds have
        passed; the job as :meth:`get` gives it (None for an unknown id)."""
        with self._lock:
            job = self._jobs.get(job_id)
        if job is None:
            return None
        job.finished.wait(timeout)
        return self.get(job_id)

    def list(self) -> list[dict[str, Any]]:
        with self._lock:
            return [j.to_dict() for j in sorted(self._jobs.values(), key=lambda j: -j.id)]
