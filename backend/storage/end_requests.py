"""End requests: how a process that does not hold a live session asks the one that does to
end it (multi-process layouts: shards with an API process, replicas).

A study researcher's "end their trial" or "exclude" reaches the API process, while the
trial's session ticks on a shard. The API process sets the session row's ``end_request``
(:func:`request_end`); the shard's registry, in its once-a-second flush loop, takes the
requests addressed to its live sessions (:func:`take_end_requests`, a primary-key lookup
bounded by the sessions it holds) and ends them. The database is the channel because every
process already has it, it survives a restart of either side, and it needs no addresses or
credentials between processes. Plain synchronous functions, called in a thread.
"""

from __future__ import annotations

from collections.abc import Collection

from sqlalchemy import Engine, select, update
from sqlalchemy.orm import Session

from backend.storage.models import PlaySession, SessionState

REASON_MAX = 200  # the column's width


def request_end(db: Session, public_id: str, reason: str) -> bool:
    """Ask the session's process to end the live session ``public_id`` (committed); False
    if there is none by that id or it has already ended."""
    done = db.execute(
        update(PlaySession)
        .where(PlaySession.public_id == public_id, PlaySession.state != SessionState.ENDED)
        .values(end_request=(reason or "ended remotely")[:REASON_MAX])
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def take_end_requests(engine: Engine, session_ids: Collection[int]) -> dict[int, str]:
    """The end requests addressed to ``session_ids`` (this process's live sessions), by
    session id, cleared as they are taken so each is acted on once."""
    if not session_ids:
        return {}
    ids = list(session_ids)
    with Session(engine) as db, db.begin():
        rows = db.execute(
            select(PlaySession.id, PlaySession.end_request).where(
                PlaySession.id.in_(ids), PlaySession.end_request.is_not(None)
            )
        ).all()
        if rows:
            db.execute(
                update(PlaySession)
                .where(PlaySession.id.in_([r[0] for r in rows]))
                .values(end_request=None)
            )
    return {sid: reason or "" for sid, reason in rows}


__all__ = ["REASON_MAX", "request_end", "take_end_requests"]
