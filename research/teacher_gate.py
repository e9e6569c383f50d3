"""A scripted teacher at the Human-Gated Controller's switch that corrects the learner.

Thesis §3.2.2: in a HGC the person watches the robot and takes over when it goes wrong;
the HCC then acts, and only those ticks are learned. :class:`CorrectionGate` scripts that
person with a hand-coded teacher running alongside the learner on the same perceptions:
each tick both propose an action, and the gate hands control to the teacher when the
learner's proposal *departs* from the teacher's by more than ``threshold`` (the largest
per-dimension difference in [-1, 1] units, :func:`departure`). The teacher keeps control
until the learner has agreed with it for ``hold`` ticks in a row. This is DAgger-style
tutelage: corrections land exactly where the learner's own trajectory goes, including
around subtask switches the learner gets wrong, and nowhere else.

:class:`~research.train_hgc.ConfidenceGate` switches on the learner's confidence
instead (the person does not look at what the robot does, only at whether it is sure).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def departure(learner_unit: np.ndarray, teacher_unit: np.ndarray) -> float:
    """How far the learner's proposal is from the teacher's: max |difference| in [-1, 1] units.

    A non-finite proposal departs infinitely (the teacher must take over).
    """
    a = np.asarray(learner_unit, dtype=float)
    b = np.asarray(teacher_unit, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"proposals differ in shape: {a.shape} vs {b.shape}")
    if not np.all(np.isfinite(a)):
        return float("inf")
    return float(np.max(np.abs(a - b))) if a.size else 0.0


@dataclass
class CorrectionGate:
    """The scripted person at the HGC switch, watching actions (DAgger-style corrections).

    Parameters
    ----------
    threshold
        The teacher takes over when :func:`departure` exceeds this ([-1, 1] units; a
        one-step change of a discrete dimension of three values is 1).
    hold
        Once on, the teacher gives control back after this many consecutive ticks on which
        the learner's proposal was within ``threshold``.
    """

    threshold: float = 0.25
    hold: int = 10
    _agreed: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not self.threshold > 0:
            raise ValueError("threshold must be > 0")
        if self.hold < 1:
            raise ValueError("hold must be >= 1")

    def reset(self) -> None:
        self._agreed = 0

    def want_on(self, enabled: bool, departure: float) -> bool:
        """Whether the teacher should act this tick, given whether it acted the last one
        and how far the learner's proposal for this tick is from the teacher's."""
        if not departure <= self.threshold:  # also catches NaN
            self._agreed = 0
            return True
        self._agreed += 1
        return enabled and self._agreed < self.hold


__all__ = ["CorrectionGate", "departure"]
