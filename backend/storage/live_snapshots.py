"""Live snapshots in the database: written by the process that ticks the sessions, read by
whichever process serves the dashboard (:class:`~backend.storage.models.LiveSnapshot`,
:class:`~backend.storage.models.LearnerHistoryEntry`). Plain synchronous functions; the
registry calls them in a thread."""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Engine, delete, insert, select
from sqlalchemy.orm import Session

from backend.storage.models import (
    LearnerHistoryEntry,
    LiveSnapshot,
    PlaySession,
    SessionState,
    as_utc,
)


@dataclass(frozen=True)
class Snapshot:
    """One session's figures at one instant (what a :class:`LiveSnapshot` row holds)."""

    session_id: int
    published_at: datetime
    status: dict[str, Any]
    lag: dict[str, Any]
    learner: dict[str, Any]
    frame: str | None = None  # the newest frame, as the websocket sent it


@dataclass
class PendingSnapshots:
    """What the sessions produced since the last write: the newest snapshot of each
    session and every learner-history entry, in order. Bounded by the live sessions: one
    snapshot each, and the history entries of one write interval."""

    snapshots: dict[int, Snapshot] = field(default_factory=dict)
    history: list[tuple[int, int, dict[str, Any]]] = field(default_factory=list)

    def add(self, snapshot: Snapshot, history_entry: dict[str, Any] | None) -> None:
        self.snapshots[snapshot.session_id] = snapshot
        if history_entry is not None:
            self.history.append((snapshot.session_id, int(history_entry["tick"]), history_entry))

    def take(self) -> PendingSnapshots:
        """Everything pending, leaving this empty."""
        out = PendingSnapshots(self.snapshots, self.history)
        self.snapshots, self.history = {}, []
        return out

    def __bool__(self) -> bool:
        return bool(self.snapshots or self.history)


def write_snapshots(engine: Engine, replica: str, pending: PendingSnapshots) -> None:
    """Replace the sessions' snapshot rows and append their history entries, in one
    transaction (a failed batch is dropped, not retried: each entry is written once). Core
    statements, no ORM objects: this runs every second beside ticking sessions."""
    ids = list(pending.snapshots)
    with engine.begin() as conn:
        if ids:
            conn.execute(delete(LiveSnapshot).where(LiveSnapshot.session_id.in_(ids)))
            conn.execute(
                insert(LiveSnapshot),
                [
                    {
                        "session_id": s.session_id,
                        "replica": replica,
                        "published_at": s.published_at,
                        "status": s.status,
                        "lag": s.lag,
                        "learner": s.learner,
                        "frame": s.frame,
                    }
                    for s in pending.snapshots.values()
                ],
            )
        if pending.history:
            conn.execute(
                insert(LearnerHistoryEntry),
                [
                    {"session_id": sid, "tick": tick, "entry": entry}
                    for sid, tick, entry in pending.history
                ],
            )


def delete_snapshots(engine: Engine, session_ids: list[int]) -> None:
    """Drop the snapshot rows of sessions that ended (their history stays)."""
    if session_ids:
        with Session(engine) as db, db.begin():
            db.execute(delete(LiveSnapshot).where(LiveSnapshot.session_id.in_(session_ids)))


def delete_replica_snapshots(engine: Engine, replica: str) -> None:
    """Drop every snapshot a replica published (it starts afresh: its sessions ended)."""
    with Session(engine) as db, db.begin():
        db.execute(delete(LiveSnapshot).where(LiveSnapshot.replica == replica))


def load_snapshot(db: Session, session_id: int) -> LiveSnapshot | None:
    """The session's snapshot row if it is live (not ended) and has one."""
    row = db.get(LiveSnapshot, session_id)
    if row is None:
        return None
    state = db.scalar(select(PlaySession.state).where(PlaySession.id == session_id))
    return None if state is SessionState.ENDED else row


def snapshot_age_seconds(row: LiveSnapshot) -> float:
    """How long ago the snapshot was published, in seconds (≥ 0, to the millisecond)."""
    return round(max(0.0, (datetime.now(UTC) - as_utc(row.published_at)).total_seconds()), 3)


def load_statuses(db: Session, session_ids: list[int]) -> dict[int, dict[str, Any]]:
    """The published ``status`` of those sessions that have a snapshot, by session id."""
    if not session_ids:
        return {}
    rows = db.execute(
        select(LiveSnapshot.session_id, LiveSnapshot.status).where(
            LiveSnapshot.session_id.in_(session_ids)
        )
    )
    return {sid: status for sid, status in rows}


def load_history(db: Session, session_id: int, limit: int) -> list[dict[str, Any]]:
    """The session's newest ``limit`` learner-history entries, oldest first."""
    rows = db.scalars(
        select(LearnerHistoryEntry.entry)
        .where(LearnerHistoryEntry.session_id == session_id)
        .order_by(LearnerHistoryEntry.tick.desc())
        .limit(limit)
    )
    return list(reversed(list(rows)))
