"""A scope's demonstrated pairs, re-aligned to their frames, held in bounded memory.

The crowd trainer feeds a :class:`PairPool` the scope's per-tick log in batches of rows, in
the order they were stored (``samples.id``), each batch only the rows after the last one
read (:meth:`PairPool.feed`); the pool

* re-aligns each demonstrator action to the perception of the frame it answered, once per
  answered frame (as :mod:`backend.storage.demonstrations` does for a whole session: a late
  or held action is one decision about the frame it answered). Per session it keeps the
  perceptions of the last :data:`REALIGN_WINDOW` ticks; an action answering an older frame
  (a lag beyond 20 s) is dropped, and at most :data:`OPEN_SESSIONS` sessions are followed at
  once (the least recently fed is forgotten: a long-idle session's next pairs re-start its
  window);
* keeps per demonstrator (user) an :class:`~backend.crowd.sampler.EvenSample` of their
  pairs, evenly spaced over everything they demonstrated. The per-demonstrator capacity is
  ``max(min_per_demonstrator, min(max_per_demonstrator, budget // k))`` for ``k``
  demonstrators, so the pool holds at most ``max(budget, k · min_per_demonstrator)`` pairs
  (≈ 150 bytes each for the AIBO's 24 + 10 dimensions) however large the scope grows;
* counts every pair it has seen per demonstrator, and the pairs stored after a mark (the
  newest sample a crowd version was built from): the trainer's "M new pairs" trigger.

Pure numpy: the database reading is :func:`backend.crowd.log.iter_log_rows`.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from backend.crowd.sampler import EvenSample

REALIGN_WINDOW = 600
"""Ticks of perception kept per session for re-alignment (20 s at 30 Hz)."""
OPEN_SESSIONS = 2000
"""Sessions followed at once (their re-alignment windows)."""


@dataclass(frozen=True)
class LogRows:
    """A chunk of per-tick log rows, in stored order (:func:`backend.crowd.log.iter_log_rows`).

    ``frames`` is -1 where no frame was answered; ``actions`` rows are zeros where
    ``has_action`` is False. Vectors are float32 in physical units.
    """

    ids: np.ndarray  # (m,) int64 samples.id
    sessions: np.ndarray  # (m,) int64
    users: np.ndarray  # (m,) int64, -1 for a deleted user
    ticks: np.ndarray  # (m,) int64
    frames: np.ndarray  # (m,) int64
    wall: np.ndarray  # (m,) float64
    perceptions: np.ndarray  # (m, d_in) float32
    actions: np.ndarray  # (m, d_out) float32
    has_action: np.ndarray  # (m,) bool

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class HeldPairs:
    """The pool's pairs, in logged (wall-time) order."""

    perceptions: np.ndarray  # (n, d_in) float32
    actions: np.ndarray  # (n, d_out) float32
    users: np.ndarray  # (n,) int64
    sessions: np.ndarray  # (n,) int64
    frames: np.ndarray  # (n,) int64
    wall: np.ndarray  # (n,) float64
    sample_ids: np.ndarray  # (n,) int64: the row whose action it was

    def __len__(self) -> int:
        return len(self.users)


class _Session:
    """Re-alignment state of one session: recent perceptions by tick, frames answered."""

    __slots__ = ("answered", "perception_at")

    def __init__(self) -> None:
        self.perception_at: OrderedDict[int, np.ndarray] = OrderedDict()
        self.answered: OrderedDict[int, None] = OrderedDict()

    def pair(self, tick: int, frame: int, perception: np.ndarray) -> np.ndarray | None:
        """Record tick ``tick``'s perception; the perception of ``frame`` if this row's
        action is the first answer to it (else None). ``frame`` < 0: no action."""
        self.perception_at[tick] = perception
        while self.perception_at and next(iter(self.perception_at)) < tick - REALIGN_WINDOW:
            self.perception_at.popitem(last=False)
        while self.answered and next(iter(self.answered)) < tick - REALIGN_WINDOW:
            self.answered.popitem(last=False)
        if frame < 0 or frame > tick or frame in self.answered:
            return None
        p = self.perception_at.get(frame)
        if p is None:  # older than the window, or its tick was never stored
            return None
        self.answered[frame] = None
        return p


class PairPool:
    """Demonstrated pairs of one scope in bounded memory (module docstring).

    Parameters
    ----------
    d_in, d_out
        Perception and action dimensions.
    budget
        Pairs held in all (shared evenly by the demonstrators).
    max_per_demonstrator, min_per_demonstrator
        Bounds of one demonstrator's share.
    """

    def __init__(
        self,
        d_in: int,
        d_out: int,
        *,
        budget: int = 100_000,
        max_per_demonstrator: int = 4000,
        min_per_demonstrator: int = 64,
    ) -> None:
        if not 2 <= min_per_demonstrator <= max_per_demonstrator <= budget:
            raise ValueError("need 2 <= min_per_demonstrator <= max_per_demonstrator <= budget")
        self.d_in, self.d_out = d_in, d_out
        self.budget = budget
        self.max_per_demonstrator = max_per_demonstrator
        self.min_per_demonstrator = min_per_demonstrator
        self.read_through = 0  # newest samples.id fed
        self.mark = 0  # pairs of rows after this samples.id are "new"
        self.new_pairs = 0
        self._sessions: OrderedDict[int, _Session] = OrderedDict()
        self._samples: dict[int, EvenSample] = {}

    # -- feeding -----------------------------------------------------------------------------
    def feed(self, rows: LogRows) -> int:
        """Take a batch of log rows (stored order, all after :attr:`read_through`); returns
        the pairs it added."""
        if not len(rows):
            return 0
        if rows.perceptions.shape[1:] != (self.d_in,) or rows.actions.shape[1:] != (self.d_out,):
            raise ValueError("rows do not have the pool's dimensions")
        keep: list[int] = []
        found: list[np.ndarray] = []
        for i in range(len(rows)):
            sid = int(rows.sessions[i])
            state = self._sessions.get(sid)
            if state is None:
                state = self._sessions[sid] = _Session()
                if len(self._sessions) > OPEN_SESSIONS:
                    self._sessions.popitem(last=False)
            else:
                self._sessions.move_to_end(sid)
            frame = int(rows.frames[i]) if rows.has_action[i] else -1
            p = state.pair(int(rows.ticks[i]), frame, rows.perceptions[i])
            if p is not None:
                keep.append(i)
                found.append(p)
        self.read_through = max(self.read_through, int(rows.ids.max()))
        if not keep:
            return 0
        idx = np.array(keep)
        perceptions = np.array(found, dtype=np.float32).reshape(len(idx), self.d_in)
        self.new_pairs += int(np.sum(rows.ids[idx] > self.mark))
        users = rows.users[idx]
        for u in np.unique(users):
            sel = users == u
            self._sample(int(u)).add_many(
                x=perceptions[sel],
                y=rows.actions[idx][sel],
                session=rows.sessions[idx][sel],
                frame=rows.frames[idx][sel],
                wall=rows.wall[idx][sel],
                sample_id=rows.ids[idx][sel],
            )
        self._rebalance()
        return len(idx)

    def _sample(self, user: int) -> EvenSample:
        s = self._samples.get(user)
        if s is None:
            s = self._samples[user] = EvenSample(
                self._capacity(len(self._samples) + 1),
                {
                    "x": ((self.d_in,), np.float32),
                    "y": ((self.d_out,), np.float32),
                    "session": ((), np.int64),
                    "frame": ((), np.int64),
                    "wall": ((), np.float64),
                    "sample_id": ((), np.int64),
                },
            )
        return s

    def _capacity(self, k: int) -> int:
        share = min(self.max_per_demonstrator, self.budget // max(k, 1))
        return max(self.min_per_demonstrator, share)

    def _rebalance(self) -> None:
        cap = self._capacity(len(self._samples))
        for s in self._samples.values():
            if s.capacity != cap:
                s.resize(cap)

    # -- the trainer's view ------------------------------------------------------------------
    def set_mark(self, sample_id: int) -> None:
        """Pairs of rows stored after ``sample_id`` count as new from now on (the newest
        row a version was built from); resets :attr:`new_pairs` if nothing newer was read."""
        self.mark = int(sample_id)
        if self.read_through <= self.mark:
            self.new_pairs = 0

    def drop(self, users: set[int]) -> None:
        """Forget these demonstrators' pairs (excluded participants)."""
        for u in users:
            self._samples.pop(int(u), None)
        self._rebalance()

    def counts(self) -> dict[int, int]:
        """Pairs seen per demonstrator (all of them, not only those held)."""
        return {u: s.seen for u, s in self._samples.items()}

    def held(self) -> int:
        return sum(len(s) for s in self._samples.values())

    def pairs(self) -> HeldPairs:
        """Everything held, in logged order."""
        parts = [(u, s.arrays()) for u, s in self._samples.items() if len(s)]
        if not parts:
            return HeldPairs(
                np.zeros((0, self.d_in), np.float32),
                np.zeros((0, self.d_out), np.float32),
                *(np.zeros(0, np.int64) for _ in range(3)),
                np.zeros(0),
                np.zeros(0, np.int64),
            )
        wall = np.concatenate([a["wall"] for _, a in parts])
        order = np.lexsort((np.concatenate([a["sample_id"] for _, a in parts]), wall))

        def cat(key: str) -> np.ndarray:
            return np.concatenate([a[key] for _, a in parts])[order]

        return HeldPairs(
            perceptions=cat("x"),
            actions=cat("y"),
            users=np.concatenate([np.full(len(a["wall"]), u) for u, a in parts])[order],
            sessions=cat("session"),
            frames=cat("frame"),
            wall=wall[order],
            sample_ids=cat("sample_id"),
        )
