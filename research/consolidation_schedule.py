"""When a learner with a consolidation step runs it, in the study's protocols: the schedule
of a live session's worker (:mod:`backend.sessions.consolidation`), in ticks.

The worker runs the step in a background job and replays the pairs that arrived meanwhile
onto the result, which leaves the learner that the in-line step here leaves; so a protocol
that calls :meth:`Consolidation.learned` once per tick trains what a live session would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from backend.core.config import Settings
from backend.learners.base import Learner


@dataclass
class Consolidation:
    """A live session's worker's schedule, in ticks: the learner's consolidation step after
    every ``every`` demonstrated pairs (0: never), and after ``idle_ticks`` ticks without
    one once at least ``idle_min_pairs`` arrived since the last (0: not then). The worker
    runs it in the background and replays the pairs that arrived meanwhile onto the result,
    which leaves the learner this in-line step leaves."""

    learner: Learner
    every: int
    idle_ticks: int = 0
    idle_min_pairs: int = 30
    since: int = 0
    idle: int = 0
    reports: list[dict[str, Any] | None] = field(default_factory=list)

    def learned(self, n: int) -> None:
        """One tick, in which ``n`` pairs (0 or 1) were learned."""
        if not (self.every and self.learner.consolidates):
            return
        self.since += n
        self.idle = 0 if n else self.idle + 1
        idle = self.idle_ticks and self.idle >= self.idle_ticks
        if self.since >= self.every or (idle and self.since >= self.idle_min_pairs):
            self.since = 0
            self.reports.append(self.learner.consolidate())

    def finish(self) -> None:
        """The teacher lets go for good (the end of the demonstrations): the idle rule's
        consolidation, if enough was taught since the last."""
        if self.every and self.learner.consolidates and self.since >= self.idle_min_pairs:
            self.since = 0
            self.reports.append(self.learner.consolidate())


CONSOLIDATE_EVERY: int = Settings.model_fields["consolidate_every_pairs"].default
"""A live server's default: demonstrated pairs between consolidations."""
CONSOLIDATE_IDLE_TICKS = round(Settings.model_fields["consolidate_idle_seconds"].default * 30)
"""A live server's default: ticks without a pair after which it consolidates (30 Hz)."""

__all__ = ["CONSOLIDATE_EVERY", "CONSOLIDATE_IDLE_TICKS", "Consolidation"]
