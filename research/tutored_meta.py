"""Human-Gated tutelage of the §5.3.2 meta-expert policy (DAgger-style corrections).

The batch protocol gives the meta-experts one demonstration per location, so every state
the policy reaches off those trajectories (a ball lost while aiming, a seek from where the
aim left the robot) is outside its data; on the multimap scorer that, and not the
transitioner, is where subtask-pure meta-experts lose most of their trials
(docs/results.md). This module teaches the meta-expert policy where it goes, as
:mod:`research.train_hgc` teaches a single learner: in rounds of one episode per
field-test location, the meta-experts act under the HCC's transitioner, the same HCC
watches, and a :class:`~research.teacher_gate.CorrectionGate` hands it control where
the meta-experts' action departs from its own. Only the HCC's ticks are collected, each with
the subtask the HCC is in (what the demonstrations record). Between rounds the meta-experts
are rebuilt from all pairs so far; within a round they do not change (batch DAgger).

Two builders, the two rows of :mod:`research.evaluate_policy`:

* ``subtask_meta_hgc``: one SOGP per ground-truth subtask (the protocol's ceiling, as
  ``subtask_meta``; a diagnostic, not a learner).
* ``roger_meta_hgc``: ROGER learns every collected pair online (it never sees the subtask);
  after the last round its split refinement runs once more over all pairs, and the thesis'
  plurality mapping groups its experts into the meta-experts that are field-tested.

Ticks on which a kick or block motion plays are neither taught nor collected: the robot
ignores every command then (:func:`~research.train_batch.commanded_ticks`), and the
MGS HCC sends "kick 0" during its own kick, which taught as data says "do not kick here".
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.loop.policy import threshold_discrete
from backend.sim.aibo import MOTION_TICKS, motion_for
from backend.sim.aibo_spaces import (
    AIBO_ACTUATION,
    AIBO_PERCEPTION,
    KICK_INDEX,
)
from backend.sim.controllers import make_controller
from backend.sim.controllers.base import Controller
from backend.sim.field_test import choose_locations, run_trial, trial_seed
from research.meta_experts import MetaExperts
from research.tasks import get_task
from research.teacher_gate import CorrectionGate
from research.train_hgc import HGC_SEED_OFFSET, action_departure

Builder = Callable[[np.ndarray, np.ndarray, np.ndarray], MetaExperts]
"""Meta-experts from all pairs so far: ``build(X, Y, states)`` (unit-scaled pairs)."""
Learn = Callable[[np.ndarray, np.ndarray], None]
"""Called with every collected pair (unit-scaled), e.g. ``roger.update``."""


def motion_ticks(action: np.ndarray) -> int:
    """Ticks after this one during which the robot ignores commands, for an executed
    physical action: a kick's or block's motion, otherwise none."""
    motion = motion_for(float(action[KICK_INDEX]))
    return 0 if motion is None else MOTION_TICKS[motion] - 1


class TutoredMetaPolicy:
    """Meta-experts acting under an HCC's transitioner, corrected by that same HCC.

    Each tick the HCC decides on the perception (its state machine, timers and action); the
    meta-expert of the state it is then in proposes an action. With ``gate`` ``None`` the
    meta-experts always act (the field-tested policy, the same as
    :class:`~research.meta_experts.MetaExpertPolicy`). With a gate, the HCC acts
    whenever the gate says so, and each of its ticks is appended to ``collected`` as
    ``(x, y, state)`` in unit scale. ``demonstration_ticks`` and ``ticks`` count since
    construction (``reset`` starts an episode, not a tally).
    """

    name = "meta_tutored"

    def __init__(
        self,
        meta: MetaExperts,
        make_hcc: Callable[[], Controller],
        gate: CorrectionGate | None = None,
    ) -> None:
        self.meta = meta
        self.hcc = make_hcc()
        if len(self.hcc.states) != len(meta.models):
            raise ValueError(
                f"{len(meta.models)} meta-experts for a transitioner of {len(self.hcc.states)}"
            )
        self.gate = gate
        self.collected: list[tuple[np.ndarray, np.ndarray, int]] = []
        self.demonstration_ticks = self.ticks = 0
        self._teaching = False
        self._busy = 0

    def reset(self) -> None:
        self.hcc.reset()
        if self.gate is not None:
            self.gate.reset()
        self._teaching = False
        self._busy = 0

    def act(self, perception: np.ndarray) -> np.ndarray:
        p = AIBO_PERCEPTION.check(perception)
        theirs = np.asarray(self.hcc.act(p), dtype=float)
        state = self.hcc.state_index
        x = AIBO_PERCEPTION.to_unit(p)
        y, _ = self.meta.models[state].predict_mean_var(x)
        y = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y)):
            y = np.zeros(len(AIBO_ACTUATION))
        mine = threshold_discrete(AIBO_ACTUATION.clip(AIBO_ACTUATION.from_unit(y)), AIBO_ACTUATION)
        if self.gate is None:
            return mine
        if self._busy > 0:
            # A motion plays and ignores every command: nothing to correct or learn.
            self._busy -= 1
            return mine
        self.ticks += 1
        self._teaching = self.gate.want_on(self._teaching, action_departure(mine, theirs))
        executed = theirs if self._teaching else mine
        if self._teaching:
            self.collected.append((x, AIBO_ACTUATION.to_unit(theirs), state))
            self.demonstration_ticks += 1
        self._busy = motion_ticks(executed)
        return executed


@dataclass
class TutoredMeta:
    """Meta-experts after tutelage, with every pair they were built from and the cost."""

    meta: MetaExperts
    X: np.ndarray
    Y: np.ndarray
    states: np.ndarray
    rounds: list[dict[str, int]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def demonstration_ticks(self) -> int:
        """HCC ticks collected by the gate over all rounds (batch pairs not included)."""
        return sum(r["demonstration_ticks"] for r in self.rounds)

    def summary(self) -> dict[str, Any]:
        return {
            "demonstration_ticks": self.demonstration_ticks,
            "ticks": sum(r["ticks"] for r in self.rounds),
            "rounds": self.rounds,
            "train_seconds": round(self.seconds, 1),
            **self.meta.summary(),
        }


def tutor_meta_experts(
    task: str,
    seed: int,
    X: np.ndarray,
    Y: np.ndarray,
    states: np.ndarray,
    build: Builder,
    *,
    learn: Learn | None = None,
    finish: Callable[[], None] | None = None,
    rounds: int = 3,
    episode_ticks: int = 1800,
    stop_share: float = 0.05,
    locations: Sequence[int] | None = None,
) -> TutoredMeta:
    """Tutelage rounds of the meta-expert policy built from ``(X, Y, states)``.

    Parameters
    ----------
    task
        A task with subtasks (the multimap scorer); its HCC is transitioner and teacher.
    seed
        Evaluation seed; episodes use ``trial_seed(seed + HGC_SEED_OFFSET, location, round)``
        (the seeds of :func:`~research.train_hgc.train_hgc`).
    X, Y, states
        The batch pairs (unit scale) and their subtasks.
    build
        Builds the meta-experts from all pairs so far, before every round and at the end.
    learn
        Receives every collected pair as it is collected (ROGER's online update).
    finish
        Called once after the last round, before the final build (ROGER's refinement).
    rounds, episode_ticks, stop_share
        At most ``rounds`` rounds of one episode per location, each episode at most
        ``episode_ticks``; stop after a round in which the HCC acted on fewer than
        ``stop_share`` of the ticks.
    locations
        1-based field-test locations (default all 13).
    """
    t = get_task(task)
    if rounds < 1 or episode_ticks < 1:
        raise ValueError("rounds and episode_ticks must be >= 1")
    chosen = choose_locations(locations)
    t0 = time.perf_counter()
    Xs, Ys, Ss = [np.asarray(X, float)], [np.asarray(Y, float)], [np.asarray(states, np.int64)]
    meta = build(Xs[0], Ys[0], Ss[0])
    log: list[dict[str, int]] = []
    for r in range(rounds):
        policy = TutoredMetaPolicy(meta, lambda: make_controller(t.controller), CorrectionGate())
        wins = 0
        for loc in chosen:
            ok, _, _ = run_trial(
                policy,
                t.game,
                loc.start,
                trial_seed(seed + HGC_SEED_OFFSET, loc.index, r),
                max_ticks=episode_ticks,
            )
            wins += int(ok)
        new = policy.collected
        if learn is not None:
            for x, y, _ in new:
                learn(x, y)
        if new:
            Xs.append(np.array([c[0] for c in new]))
            Ys.append(np.array([c[1] for c in new]))
            Ss.append(np.array([c[2] for c in new], dtype=np.int64))
        log.append(
            {
                "round": r + 1,
                "demonstration_ticks": policy.demonstration_ticks,
                "ticks": policy.ticks,
                "wins": wins,
            }
        )
        last = r == rounds - 1 or policy.demonstration_ticks < stop_share * policy.ticks
        if last and finish is not None:
            finish()
        meta = build(np.concatenate(Xs), np.concatenate(Ys), np.concatenate(Ss))
        if last:
            break
    return TutoredMeta(
        meta,
        np.concatenate(Xs),
        np.concatenate(Ys),
        np.concatenate(Ss),
        log,
        time.perf_counter() - t0,
    )


__all__ = ["TutoredMeta", "TutoredMetaPolicy", "motion_ticks", "tutor_meta_experts"]
