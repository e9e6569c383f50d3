"""A learned policy under a scripted teacher: HGC tutelage with DAgger-style corrections.

Each tick the teacher (a hand-coded controller) and the learned policy both see the
perception and propose an action; a :class:`~research.teacher_gate.CorrectionGate`
decides who acts. While the teacher acts, its action is what the robot does and the pair
(perception, teacher's action) is learned online at once; while the learner acts nothing
is learned (thesis §3.2.2: the HGC's demonstrator is on or off, and only its ticks train).
The teacher runs its own state machine on every tick, so it always knows what *it* would do
here, even along a trajectory the learner chose.

With ``explicit_state`` (AQ+, thesis §5.2.4) the learned policy carries a subtask in
``state`` that is one more input and one more output: the input is the subtask the robot is
in (the learner's own, or the teacher's after a tick the teacher acted — the platform's
explicit state is whatever the last action set), the target is the subtask the teacher
moves to, and a learner whose subtask differs from the teacher's departs by a whole step.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from backend.learners.base import Learner
from backend.sim.controllers.base import Controller
from backend.sim.spaces import Space
from research.teacher_gate import CorrectionGate, departure


class Acting(Protocol):
    """A learned policy: ``reset()`` and ``act(perception)`` in physical units."""

    def reset(self) -> None: ...

    def act(self, perception: np.ndarray) -> np.ndarray: ...


class TutoredPolicy:
    """``reset()`` / ``act(perception)`` for a learner being taught by ``teacher``.

    Parameters
    ----------
    teacher
        The hand-coded controller (its ``state_index`` is the explicit state).
    learned
        The learner's policy (``act`` in physical units; with ``explicit_state`` it has a
        writable ``state``), built around ``learner``.
    learner
        The learner ``learned`` predicts with; taught here with ``update``.
    perception, actuation
        The learner's spaces (with the state dimension last when ``explicit_state``).
    gate
        Who acts; a fresh ``CorrectionGate()`` by default.
    explicit_state
        The learner also learns the teacher's subtask (AQ+).

    Attributes
    ----------
    demonstration_ticks, ticks, switches : int
        Ticks the teacher acted (= pairs learned), ticks in total, gate changes (since
        construction; ``reset`` starts an episode, not a tally).
    """

    def __init__(
        self,
        teacher: Controller,
        learned: Acting,
        learner: Learner,
        perception: Space,
        actuation: Space,
        *,
        gate: CorrectionGate | None = None,
        explicit_state: bool = False,
    ) -> None:
        if (learner.in_dim, learner.out_dim) != (len(perception), len(actuation)):
            raise ValueError(
                f"learner is {learner.in_dim}->{learner.out_dim} but the spaces are "
                f"{len(perception)}->{len(actuation)}"
            )
        if explicit_state and not isinstance(getattr(learned, "state", None), int):
            raise ValueError("explicit_state needs a learned policy with an int `state`")
        self.teacher = teacher
        self.learned = learned
        self.learner = learner
        self.perception = perception
        self.actuation = actuation
        self.gate = gate or CorrectionGate()
        self.explicit_state = explicit_state
        self.teaching = False
        self.demonstration_ticks = self.ticks = self.switches = 0

    def reset(self) -> None:
        self.teacher.reset()
        self.learned.reset()
        self.gate.reset()
        self.teaching = False

    def _state(self) -> int:
        return int(getattr(self.learned, "state", 0)) if self.explicit_state else 0

    def _with_state(self, v: np.ndarray, state: int) -> np.ndarray:
        return np.append(v, float(state)) if self.explicit_state else np.asarray(v, dtype=float)

    def act(self, perception: np.ndarray) -> np.ndarray:
        """The action the robot takes this tick (teacher's or learner's); teaches if teacher's."""
        p = np.asarray(perception, dtype=float)
        before = self._state()
        mine = np.asarray(self.learned.act(p), dtype=float)
        theirs = np.asarray(self.teacher.act(p), dtype=float)
        t_state = self.teacher.state_index
        l_state = self._state()
        dep = departure(
            self.actuation.to_unit(self._with_state(mine, l_state)),
            self.actuation.to_unit(self._with_state(theirs, t_state)),
        )
        on = self.gate.want_on(self.teaching, dep)
        self.switches += on != self.teaching
        self.teaching = on
        self.ticks += 1
        if not on:
            return mine
        x = self.perception.to_unit(self._with_state(p, before))
        y = self.actuation.to_unit(self._with_state(theirs, t_state))
        self.learner.update(x, y)
        self.demonstration_ticks += 1
        if self.explicit_state:
            # The platform's explicit state is what the executed action set.
            setattr(self.learned, "state", t_state)  # noqa: B010
        return theirs


__all__ = ["TutoredPolicy"]
