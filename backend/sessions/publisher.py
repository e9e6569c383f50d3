"""Live snapshots out of a session process: :class:`SnapshotPublisher`.

When other processes serve the dashboard (shards with an API process, or replicas behind
one proxy), a live session's figures live only in the process that ticks it, and every
dashboard request about it would have to reach that process, beside its ticks. Instead
each session hands the publisher its figures once a second, right after the tick that took
its learner's introspection (so the sessions' phases spread the work over the second), and
the registry's flush loop writes them to the database about once a second, in its database
thread: the latest ``status()``, reaction lag and learner internals of each session
(:class:`~backend.storage.models.LiveSnapshot`, replaced) and the new learner-history entry
(:class:`~backend.storage.models.LearnerHistoryEntry`, appended). The dashboard's process
reads those, ≤ about 2 s old, whatever number of admins ask. A session that ended loses its
snapshot row at the next write; its history stays.
"""

from __future__ import annotations

import json
import logging
import time
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Engine

from backend.storage.live_snapshots import (
    PendingSnapshots,
    Snapshot,
    delete_replica_snapshots,
    delete_snapshots,
    write_snapshots,
)
from backend.storage.sample_batch import numpy_json_default

log = logging.getLogger(__name__)


def plain_json(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with numpy scalars and arrays as Python values (a JSON column's content)."""
    return json.loads(json.dumps(doc, default=numpy_json_default))


def _plain_batch(batch: PendingSnapshots) -> PendingSnapshots:
    out = PendingSnapshots()
    for s in batch.snapshots.values():
        out.snapshots[s.session_id] = Snapshot(
            s.session_id, s.published_at, plain_json(s.status), plain_json(s.lag),
            plain_json(s.learner), s.frame,
        )  # fmt: skip
    out.history = [(sid, tick, plain_json(entry)) for sid, tick, entry in batch.history]
    return out


class SnapshotPublisher:
    """Collects the sessions' once-a-second figures on the event loop (:meth:`on_second`)
    and writes them in batches (:meth:`take` on the loop, :meth:`write` in a thread)."""

    def __init__(self, engine: Engine, replica: str, every_seconds: float = 1.0) -> None:
        self.engine = engine
        self.replica = replica
        self.every_seconds = every_seconds
        self._pending = PendingSnapshots()
        self._published: set[int] = set()  # sessions with a snapshot row
        self._last = 0.0
        self.errors = 0

    def on_second(
        self,
        session_id: int,
        status: dict[str, Any],
        lag: dict[str, Any],
        learner: dict[str, Any],
        history_entry: dict[str, Any] | None,
        frame: str | None = None,
    ) -> None:
        """A session's figures (on the event loop: kept as they are, made JSON in the
        database thread; the session builds fresh dicts each time and never changes them)
        and its newest frame (already the JSON text the websocket sent)."""
        snap = Snapshot(session_id, datetime.now(UTC), status, lag, learner, frame)
        self._pending.add(snap, history_entry)

    def due(self) -> bool:
        return time.monotonic() - self._last >= self.every_seconds

    def take(self, live_ids: set[int]) -> tuple[PendingSnapshots, list[int]]:
        """On the loop: what to write, and the published sessions no longer live."""
        self._last = time.monotonic()
        batch = self._pending.take()
        for sid in [s for s in batch.snapshots if s not in live_ids]:
            del batch.snapshots[sid]  # ended since: no row for it
        gone = sorted(self._published - live_ids)
        self._published = (self._published & live_ids) | set(batch.snapshots)
        return batch, gone

    def write(self, batch: PendingSnapshots, gone: list[int]) -> None:
        """In the database thread: write one batch. A failure is logged and counted and
        the batch dropped (its history entries with it): snapshots are figures for a view,
        never a reason to disturb the sessions, and the next second brings new ones."""
        try:
            write_snapshots(self.engine, self.replica, _plain_batch(batch))
            delete_snapshots(self.engine, gone)
        except Exception:
            self.errors += 1
            log.exception("writing %d live snapshots failed", len(batch.snapshots))

    def clear(self) -> None:
        """In the database thread: drop every snapshot row of this replica (at start, its
        sessions from before ended; at shutdown, they end)."""
        try:
            delete_replica_snapshots(self.engine, self.replica)
        except Exception:
            log.exception("clearing the live snapshots of replica %s failed", self.replica)
        self._published.clear()
