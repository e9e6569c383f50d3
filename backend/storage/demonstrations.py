"""The demonstrations in the per-tick log, per demonstrator, re-aligned to their frames.

A logged sample of tick ``t`` holds the perception of tick ``t`` and the action applied at
``t``, which answered frame ``frame_answered`` (≤ ``t``: a late or held action). What the
demonstrator *did* is "at frame ``f`` I saw perception ``f`` and sent this action", so
:func:`load_demonstrations` pairs each demonstrator action with the perception logged at the
tick of the frame it answered, once per answered frame (a held action is applied on several
ticks but was one decision). Reaction lag then does not corrupt the pairs (SPEC §2,
synchrony); how late the actions arrived is :mod:`backend.storage.lag`'s business.

The demonstrator of a session is its user (``sessions.user_id``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from backend.storage.models import PlaySession, SampleRecord


@dataclass(frozen=True)
class DemonstrationLog:
    """Demonstrated pairs in physical units, ordered by the wall time they were logged.

    Attributes
    ----------
    perceptions, actions : ndarray
        ``(n, d_in)`` and ``(n, d_out)``; row ``i`` is the action sent in answer to the
        perception of frame ``frames[i]`` of session ``sessions[i]``.
    users : ndarray
        ``(n,)`` user id of the demonstrator (-1 for a session whose user was deleted).
    sessions, frames : ndarray
        ``(n,)`` database session id and frame answered.
    """

    perceptions: np.ndarray
    actions: np.ndarray
    users: np.ndarray
    sessions: np.ndarray
    frames: np.ndarray

    def __len__(self) -> int:
        return len(self.users)

    def counts(self) -> dict[int, int]:
        """Pairs per demonstrator (user id)."""
        ids, n = np.unique(self.users, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, n, strict=True)}


def _session_pairs(
    db: Session, session_id: int, max_pairs: int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(perceptions, actions, frames, wall times) of one session, re-aligned."""
    q = select(
        SampleRecord.tick,
        SampleRecord.frame_answered,
        SampleRecord.wall_time,
        SampleRecord.perception,
        SampleRecord.demonstrator_action,
    ).where(SampleRecord.session_id == session_id)
    if max_pairs is not None:
        # the newest ticks; a little more than asked, for the frames that held actions answer
        q = q.order_by(SampleRecord.tick.desc()).limit(2 * max_pairs)
    rows = db.execute(q).all()
    if not rows:
        return None
    rows.sort(key=lambda r: r[0])
    perception_at = {r[0]: r[3] for r in rows}
    seen: set[int] = set()
    P, A, F, W = [], [], [], []
    for tick, frame, wall, _p, action in rows:
        if action is None or frame is None or frame in seen or frame > tick:
            continue
        p = perception_at.get(frame)
        if p is None:  # the frame's tick is outside the window read
            continue
        seen.add(frame)
        P.append(p)
        A.append(action)
        F.append(frame)
        W.append(wall)
    if not P:
        return None
    if max_pairs is not None and len(P) > max_pairs:
        P, A, F, W = P[-max_pairs:], A[-max_pairs:], F[-max_pairs:], W[-max_pairs:]
    return np.array(P), np.array(A), np.array(F, dtype=np.int64), np.array(W)


def load_demonstrations(
    engine: Engine,
    *,
    platform: str | None = None,
    task: str | None = None,
    session_ids: Sequence[int] | None = None,
    max_pairs_per_session: int | None = None,
) -> DemonstrationLog | None:
    """The demonstrated pairs of the sessions of ``platform`` / ``task`` (or the given
    database ``session_ids``), re-aligned as the module docstring says; ``None`` if there
    are none. ``max_pairs_per_session`` keeps only each session's newest pairs (a cheap
    read for the dashboard)."""
    q = select(PlaySession.id, PlaySession.user_id).order_by(PlaySession.id)
    if platform is not None:
        q = q.where(PlaySession.platform == platform)
    if task is not None:
        q = q.where(PlaySession.task == task)
    if session_ids is not None:
        q = q.where(PlaySession.id.in_(list(session_ids)))
    parts = []
    with Session(engine) as db:
        for sid, uid in db.execute(q).all():
            got = _session_pairs(db, sid, max_pairs_per_session)
            if got is not None:
                parts.append((sid, -1 if uid is None else uid, got))
    if not parts:
        return None
    wall = np.concatenate([g[3] for _, _, g in parts])
    order = np.argsort(wall, kind="stable")
    return DemonstrationLog(
        perceptions=np.concatenate([g[0] for _, _, g in parts])[order].astype(float),
        actions=np.concatenate([g[1] for _, _, g in parts])[order].astype(float),
        users=np.concatenate([np.full(len(g[2]), u) for _, u, g in parts])[order],
        sessions=np.concatenate([np.full(len(g[2]), s) for s, _, g in parts])[order],
        frames=np.concatenate([g[2] for _, _, g in parts])[order],
    )
