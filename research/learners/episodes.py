"""The field test's adapter for a learner with memory: each trial starts a new episode.

:func:`backend.sim.field_test.run_field_test` builds a fresh policy per trial "so no state
leaks between trials", and a hand-coded controller starts every trial in its first state.
A learner whose prediction depends on the calls before it (``temporal``) carries that state
itself: the temporal ROGER its active expert
(:meth:`~backend.learners.roger_temporal.ROGERTemporal.begin_episode`), the previous-action
SOGP its last action (:mod:`research.learners.prev_action`). :class:`EpisodicPolicy` tells
it, at the trial's start (the policy's ``reset``), that a new episode begins.
"""

from __future__ import annotations

from backend.learners.base import Learner
from backend.loop.policy import LearnedPolicy


class EpisodicPolicy(LearnedPolicy):
    """:class:`~backend.loop.policy.LearnedPolicy` whose ``reset`` starts an episode."""

    def reset(self) -> None:
        super().reset()
        self.learner.begin_episode()  # type: ignore[attr-defined]


def policy_for(learner: Learner) -> LearnedPolicy:
    """The field test's adapter for ``learner``: :class:`EpisodicPolicy` (or the
    previous-action SOGP's own) for a learner with an episode to begin, else the plain
    :class:`~backend.loop.policy.LearnedPolicy`."""
    from backend.learners.roger_temporal import ROGERTemporal
    from research.learners.prev_action import PrevActionPolicy, SOGPPrevAction

    if isinstance(learner, SOGPPrevAction):
        return PrevActionPolicy(learner)
    if isinstance(learner, ROGERTemporal):
        return EpisodicPolicy(learner)
    return LearnedPolicy(learner)


__all__ = ["EpisodicPolicy", "policy_for"]
