"""Study dataset exports as background jobs (the researcher's dashboard polls them).

A job of format ``lerobot`` writes the study's LeRobotDataset v3 (:func:`backend.studies.
dataset.write_study_lerobot`, a batch of ticks at a time) into a directory of its own under
the runner's root, then packs it into one zip (members stored, not compressed: the Parquet
files are compressed already) and removes the directory; a job of format ``parquet`` or
``csv`` writes the study's frames as one flat file (:func:`backend.studies.table_export.
write_study_table`, streamed the same way). The dashboard reads ``done / total`` frames
while it runs and downloads the file when it is done. Jobs run in a thread,
at most ``max_running`` at once (the export reads the database; the sessions must keep
their CPU), and live in memory: a restart forgets them (their files are removed at the
shutdown). At most ``keep`` finished jobs are kept; the oldest one's file goes first.
"""

from __future__ import annotations

import itertools
import shutil
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Engine

from backend.studies.dataset import write_study_lerobot
from backend.studies.table_export import write_study_table

EXPORT_FORMATS = ("lerobot", "parquet", "csv")
MEDIA_TYPES = {"lerobot": "application/zip", "parquet": "application/vnd.apache.parquet",
               "csv": "text/csv"}  # fmt: skip
SUFFIXES = {"lerobot": "lerobot.zip", "parquet": "frames.parquet", "csv": "frames.csv"}


@dataclass
class ExportJob:
    """One export of one study; fields change as the job runs (read under the lock)."""

    id: int
    study_id: int
    include_excluded: bool
    format: str = "lerobot"
    state: str = "running"  # running, done, error
    done: int = 0
    total: int = 0
    bytes: int | None = None
    episodes: int | None = None
    frames: int | None = None
    error: str | None = None
    path: Path | None = None
    started_at: float = field(default_factory=time.time)
    finished_at: float | None = None
    finished: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "study_id": self.study_id,
            "format": self.format,
            "include_excluded": self.include_excluded,
            "state": self.state,
            "done": self.done,
            "total": self.total,
            "progress": self.done / self.total
            if self.total
            else (1.0 if self.state == "done" else 0.0),
            "bytes": self.bytes,
            "episodes": self.episodes,
            "frames": self.frames,
            "error": self.error,
            "started_at": self.started_at,
            "finished_at": self.finished_at,
        }


class StudyExportRunner:
    """Starts and tracks study exports (thread-safe)."""

    def __init__(
        self, engine: Engine, root: Path | None = None, *, max_running: int = 1, keep: int = 10
    ) -> None:
        self.engine = engine
        # a directory of this process's own (several apps or replicas may share a machine)
        self.root = Path(tempfile.mkdtemp(prefix="rgame-study-exports-", dir=root))
        self.max_running = max_running
        self.keep = keep
        self._jobs: dict[int, ExportJob] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def start(
        self, study_id: int, *, include_excluded: bool = False, fmt: str = "lerobot"
    ) -> ExportJob:
        """Start a job writing ``fmt`` (:data:`EXPORT_FORMATS`); ``RuntimeError`` when too
        many run, ``ValueError`` for an unknown format."""
        if fmt not in EXPORT_FORMATS:
            raise ValueError(f"format must be one of {EXPORT_FORMATS}, got {fmt!r}")
        with self._lock:
            if sum(j.state == "running" for j in self._jobs.values()) >= self.max_running:
                raise RuntimeError("an export is already running; wait for it to finish")
            job = ExportJob(next(self._ids), study_id, include_excluded, fmt)
            self._jobs[job.id] = job
            self._forget_old()
        threading.Thread(
            target=self._run, args=(job,), name=f"export-{job.id}", daemon=True
        ).start()
        return job

    def _forget_old(self) -> None:
        finished = sorted(
            (j for j in self._jobs.values() if j.state != "running"), key=lambda j: j.id
        )
        for j in finished[: max(0, len(finished) - self.keep)]:
            if j.path is not None:
                j.path.unlink(missing_ok=True)
            del self._jobs[j.id]

    def _run(self, job: ExportJob) -> None:
        work = self.root / f"job-{job.id}"

        def progress(done: int, total: int) -> None:
            with self._lock:
                job.done, job.total = done, total

        try:
            path = self.root / f"study-{job.study_id}-export-{job.id}-{SUFFIXES[job.format]}"
            if job.format == "lerobot":
                info = write_study_lerobot(
                    self.engine, job.study_id, work / "dataset",
                    include_excluded=job.include_excluded, progress=progress,
                )  # fmt: skip
                with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as z:
                    for f in sorted((work / "dataset").rglob("*")):
                        if f.is_file():
                            z.write(f, f.relative_to(work / "dataset").as_posix())
            else:
                part = work / path.name  # moved into place once whole
                info = write_study_table(
                    self.engine, job.study_id, part, job.format,  # type: ignore[arg-type]
                    include_excluded=job.include_excluded, progress=progress,
                )  # fmt: skip
                part.replace(path)
            with self._lock:
                job.path, job.bytes = path, path.stat().st_size
                job.episodes, job.frames = info["total_episodes"], info["total_frames"]
                job.done = job.total = info["total_frames"]
                job.state = "done"
        except Exception as exc:  # reported to the dashboard, not raised
            with self._lock:
                job.error = f"{type(exc).__name__}: {exc}"
                job.state = "error"
        finally:
            shutil.rmtree(work, ignore_errors=True)
            with self._lock:
                job.finished_at = time.time()
            job.finished.set()

    def wait(self, job_id: int, timeout: float | None = None) -> ExportJob | None:
        """Block until the job has finished (done or error) or ``timeout`` passed."""
        job = self.get(job_id)
        if job is not None:
            job.finished.wait(timeout)
        return job

    def get(self, job_id: int) -> ExportJob | None:
        with self._lock:
            return self._jobs.get(job_id)

    def list(self, study_id: int) -> list[dict[str, Any]]:
        with self._lock:
            return [
                j.to_dict()
                for j in sorted(self._jobs.values(), key=lambda j: -j.id)
                if j.study_id == study_id
            ]

    def view(self, job: ExportJob) -> dict[str, Any]:
        with self._lock:
            return job.to_dict()

    def close(self) -> None:
        """Remove every file (the app is stopping; a running job's thread dies with it)."""
        shutil.rmtree(self.root, ignore_errors=True)
