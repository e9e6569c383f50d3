"""A shootout played in a live loop: when each shot ends, its verdict, and what comes next.

The live session (``backend/sessions/live.py``) plays each shot of a
:class:`~backend.sim.shootout.ShootoutPlan` as one episode on a :class:`~backend.sim.
shootout.ShootoutSoccer` (the person drives our robot through the loop's demonstrator,
the crowd policy the second robot) and asks :meth:`ShootoutMatch.after_tick` after every
tick whether the shot is over: on its first goal, or when its time ran out (the trial
clock is the shot's ``shot_seconds``). The answer says how the episode is judged for the
person (a goal is a success for a scorer, a save for a goalie), the next shot's seed, or
that the shootout is over. Plain and synchronous; the session does the waiting.
"""

from __future__ import annotations

from dataclasses import dataclass

from backend.sim.shootout import ShootoutPlan, ShootoutScore, ShootoutSoccer, ShotOutcome

SHOT_OVER_EVENT = "shot_over"
"""The frame event of the tick that decided a shot."""


@dataclass(frozen=True, slots=True)
class ShotEnd:
    """A shot that just ended: its outcome, the person's verdict on the episode, and the
    seed of the next shot (None: that was the last, the shootout is over)."""

    outcome: ShotOutcome
    success: bool
    next_seed: int | None

    @property
    def over(self) -> bool:
        return self.next_seed is None


class ShootoutMatch:
    """The shots of one live shootout (module docstring). :attr:`score` is the tally."""

    def __init__(self, plan: ShootoutPlan) -> None:
        self.plan = plan
        self.score = ShootoutScore(plan)

    def verdict(self, goal: bool) -> bool:
        """The person's success on a shot that ended with ``goal`` or without."""
        return goal if self.plan.human_role == "scorer" else not goal

    def after_tick(self, platform: ShootoutSoccer, ticks: int, time_up: bool) -> ShotEnd | None:
        """After a tick of the current shot (``ticks`` into it; ``time_up``: its time ran
        out on this tick): the shot's end, or None while it goes on (and once the
        shootout is over)."""
        if self.score.over or not (platform.goal or time_up):
            return None
        outcome = self.score.record(platform.goal, ticks)
        k = self.score.played
        nxt = None if self.score.over else self.plan.shot_seed(k)
        return ShotEnd(outcome, self.verdict(outcome.goal), nxt)
