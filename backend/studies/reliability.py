"""The data-based reliability of a study's participants (the participant table's column).

Each participant's demonstrations in their real trials (not the practice) are compared with
what a model of the *other* participants' demonstrations does in the same perceptions
(:func:`backend.crowd.reliability.estimate_reliability`, re-aligned pairs from
:func:`backend.storage.demonstrations.load_demonstrations`): 1 for a participant as
consistent with the crowd as its better half, less for one who disagrees. A participant
with fewer than :data:`MIN_PAIRS` demonstrated frames, or a study with fewer than two such
participants, gets none; the table shows beside each estimate the frames it rests on, since
one made from a few seconds of play is 1 or not by chance more than by merit (the better half
of any crowd gets 1). Only the newest :data:`PAIRS_PER_SESSION` frames of each trial are
read, and the estimate of a study is refitted at most every :data:`CACHE_SECONDS` (when a
trial has ended since), so that a researcher's page polling the table during a live study
does not take CPU from the sessions ticking beside it.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.crowd.reliability import estimate_reliability
from backend.sessions.factory import platform_spaces
from backend.storage.demonstrations import load_demonstrations
from backend.storage.models import Participant, ParticipantTrial, Study

MIN_PAIRS = 30
PAIRS_PER_SESSION = 600
CACHE_SECONDS = 30.0


@dataclass(frozen=True)
class Judgement:
    """A participant's estimate: ``reliability`` in (0, 1] from ``frames`` demonstrated
    frames (those the estimate read: at most PAIRS_PER_SESSION per trial, 1 000 in all)."""

    reliability: float
    frames: int


_cache: dict[tuple[str, int], tuple[float, int, dict[int, Judgement]]] = {}
_lock = threading.Lock()


def _ended_trials(db: Session, study_id: int) -> int:
    return int(
        db.scalar(
            select(func.count(ParticipantTrial.id))
            .join(Participant, Participant.id == ParticipantTrial.participant_id)
            .where(Participant.study_id == study_id, ParticipantTrial.ended_at.is_not(None))
        )
        or 0
    )


def estimate(db: Session, study: Study) -> dict[int, Judgement]:
    """Participant id → their judgement, for those who can be judged (uncached)."""
    rows = db.execute(
        select(ParticipantTrial.session_id, Participant.id, Participant.user_id)
        .join(Participant, Participant.id == ParticipantTrial.participant_id)
        .where(
            Participant.study_id == study.id,
            ParticipantTrial.practice.is_(False),
            ParticipantTrial.session_id.is_not(None),
        )
    ).all()
    if not rows:
        return {}
    by_user = {int(uid): int(pid) for _, pid, uid in rows}
    log = load_demonstrations(
        db.get_bind(),
        session_ids=[int(s) for s, _, _ in rows],
        max_pairs_per_session=PAIRS_PER_SESSION,
    )
    if log is None:
        return {}
    counts = log.counts()
    keep = np.isin(log.users, [u for u, n in counts.items() if n >= MIN_PAIRS and u in by_user])
    if len(np.unique(log.users[keep])) < 2:
        return {}
    perception, actuation = platform_spaces(study.platform)
    est = estimate_reliability(
        perception.to_unit(log.perceptions[keep]),
        actuation.to_unit(log.actions[keep]),
        log.users[keep],
        centers=100,
        max_per_demonstrator=1000,
    )
    return {
        by_user[int(u)]: Judgement(round(float(r), 4), int(n))
        for u, r, n in zip(est.demonstrators, est.reliability, est.samples, strict=True)
    }


def cached_estimate(db: Session, study: Study) -> dict[int, Judgement]:
    """:func:`estimate`, refitted only when a trial has ended since the last fit and that
    fit is CACHE_SECONDS old."""
    now = time.monotonic()
    key = (str(db.get_bind().engine.url), study.id)  # a test run may hold two databases
    with _lock:
        hit = _cache.get(key)
    if hit is not None and now - hit[0] < CACHE_SECONDS:
        return hit[2]
    ended = _ended_trials(db, study.id)
    if hit is not None and hit[1] == ended:
        with _lock:
            _cache[key] = (now, ended, hit[2])
        return hit[2]
    out = estimate(db, study)
    with _lock:
        _cache[key] = (now, ended, out)
        if len(_cache) > 256:  # bounded: forget the oldest
            _cache.pop(min(_cache, key=lambda k: _cache[k][0]))
    return out
