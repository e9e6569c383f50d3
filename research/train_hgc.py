"""Human-Gated tutelage (thesis §3.2.2, §5.4): a scripted gate switches the HCC on and off.

The learner is trained online through the headless :class:`~backend.loop.dogged.DoggedLoop`
with a :class:`~backend.loop.demonstrator.HumanGatedController` around the task's HCC. A
scripted :class:`ConfidenceGate` stands in for the person at the switch: it turns the HCC on
when the learner's confidence drops below ``on_below`` (the learner does not know this
situation) and off again once the confidence has stayed at or above ``off_above`` for
``hold`` ticks (the person is satisfied and lets the robot act). While it is off the learner
acts on its own (or the default controller, below τ) and nothing is learned.

A :class:`~research.teacher_gate.CorrectionGate` is the other scripted person: one who
watches the task rather than the learner's confidence. A :class:`WatchingTeacher` runs the
HCC on every tick (what the person would do here), and the gate takes control when the
learner's proposed action departs from it (DAgger-style corrections, in the states the
learner's own policy visits) and hands control back once the two have agreed for ``hold``
ticks (:func:`action_departure`; the gate's own module has the policy-side version,
:class:`~research.tutored_policy.TutoredPolicy`, outside the Dogged loop). SOGP is confident
wherever it has seen similar perceptions, including where it acts wrongly, so a confidence
gate never corrects it there; the correction gate does.

Training runs in rounds: one episode from each field-test location per round (placement
noise under a tutelage seed distinct from every evaluation seed), each ending on success or
after ``episode_ticks``. It stops after the first round in which the HCC demonstrated on
fewer than ``stop_share`` of the ticks, or after ``max_rounds``. Reported: demonstration
ticks used (the thesis' "4000 datapoints, or only 2 minutes of interaction" for the goalie),
ticks in total, gate switches.

``python -m research.train_hgc --task ugs|mgs|goalie --learner sogp|roger|lwpr
[--seed S] [--gate confidence|correction] [--locations 1,2,..] [--rounds N]
[--episode-ticks T] [--evaluate] [--json]``
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.loop.demonstrator import Controller, Demonstration, Demonstrator, HumanGatedController
from backend.loop.dogged import DoggedLoop, Prediction
from backend.loop.policy import threshold_discrete
from backend.sim.aibo_spaces import AIBO_ACTUATION
from backend.sim.task import TaskSoccer, choose_locations, trial_seed
from research.consolidation_schedule import (
    CONSOLIDATE_EVERY,
    CONSOLIDATE_IDLE_TICKS,
    Consolidation,
)
from research.hyperparams import training_settings
from research.tasks import get_task
from research.teacher_gate import CorrectionGate, departure
from research.train_batch import learner_facts, make_learner
from research.training_cli import add_output_args, finish, training_parser

HGC_SEED_OFFSET = 3000
"""Tutelage episodes for evaluation seed ``s`` use seed ``s + 3000``."""
GATES: tuple[str, ...] = ("confidence", "correction")
"""The scripted gates: on the learner's confidence, or on its departure from the teacher."""


@dataclass
class ConfidenceGate:
    """The scripted person at the HGC switch (hysteresis on the learner's confidence).

    Parameters
    ----------
    on_below
        Switch the HCC on when the learner's confidence falls below this.
    off_above
        Switch it off once the confidence has been at least this for ``hold`` ticks.
    hold
        Ticks of high confidence needed before letting the learner act.
    """

    on_below: float = 0.5
    off_above: float = 0.9
    hold: int = 30
    _streak: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not (0.0 <= self.on_below <= self.off_above <= 1.0):
            raise ValueError("need 0 <= on_below <= off_above <= 1")
        if self.hold < 1:
            raise ValueError("hold must be >= 1")

    def reset(self) -> None:
        self._streak = 0

    def want_on(self, enabled: bool, confidence: float) -> bool:
        """Whether the HCC should be on for this tick, given its state and the confidence."""
        c = confidence if math.isfinite(confidence) else 0.0
        self._streak = self._streak + 1 if c >= self.off_above else 0
        if enabled:
            return self._streak < self.hold
        return c < self.on_below


def action_departure(learner_action: np.ndarray, teacher_action: np.ndarray) -> float:
    """How far the learner's proposal is from the teacher's action, as a watcher sees it.

    Both in physical units. :func:`~research.teacher_gate.departure` (the largest
    difference in [-1, 1] units) after reading the learner's kick/block value through the
    thresholds the robot applies: a learner that would block where the teacher stands
    departs by 1 (kick against block by 2), a sub-threshold kick value by nothing.
    """
    a = threshold_discrete(np.asarray(learner_action, dtype=float), AIBO_ACTUATION)
    t = np.asarray(teacher_action, dtype=float)
    return departure(AIBO_ACTUATION.to_unit(a), AIBO_ACTUATION.to_unit(t))


class WatchingTeacher(Demonstrator):
    """A hand-coded teacher that runs on every tick, in control or not (a person watching).

    :meth:`watch` computes the teacher's action for the current perception (keeping the
    controller's state current, e.g. the goalie's sweep direction); while :attr:`enabled`
    that action is the demonstration. Unlike :class:`~backend.loop.demonstrator.
    HumanGatedController` it is not reset when switched on: the watcher knows where the
    task stands.
    """

    kind = "hgc"

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.enabled = False
        self._last: np.ndarray | None = None

    def set_enabled(self, on: bool) -> None:
        self.enabled = bool(on)

    def reset(self) -> None:
        self.controller.reset()
        self._last = None

    def watch(self, perception: np.ndarray) -> np.ndarray:
        """The teacher's action for this tick (call once per tick, before deciding)."""
        self._last = np.asarray(self.controller.act(perception), dtype=float).copy()
        return self._last

    def action(self, perception: np.ndarray, frame: int) -> Demonstration | None:
        if not self.enabled:
            return None
        if self._last is None:
            raise RuntimeError("watch() the perception before asking for the action")
        return Demonstration(self._last, frame)


Gate = ConfidenceGate | CorrectionGate


def _gate_wants(gate: Gate, hgc: Any, pred: Prediction) -> bool:
    if isinstance(gate, CorrectionGate):
        teacher = hgc.watch(pred.perception)
        return gate.want_on(hgc.enabled, action_departure(pred.action, teacher))
    return gate.want_on(hgc.enabled, pred.confidence)


class RoundTotals:
    """Totals over a tutelage's ``rounds`` (each a dict of per-round counts)."""

    rounds: list[dict[str, int]]

    @property
    def demonstration_ticks(self) -> int:
        return sum(r["demonstration_ticks"] for r in self.rounds)

    @property
    def ticks(self) -> int:
        return sum(r["ticks"] for r in self.rounds)


@dataclass
class HGCResult(RoundTotals):
    """What tutelage produced and cost."""

    task: str
    kind: str
    seed: int
    learner: Learner
    rounds: list[dict[str, int]]
    seconds: float
    gate: str = "confidence"

    def summary(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "protocol": "hgc",
            "gate": self.gate,
            "task": self.task,
            "learner": self.kind,
            "seed": self.seed,
            "demonstration_ticks": self.demonstration_ticks,
            "ticks": self.ticks,
            "demonstration_seconds": round(self.demonstration_ticks / 30, 1),
            "rounds": self.rounds,
            "seconds": round(self.seconds, 1),
        }
        d.update(learner_facts(self.learner))
        return d


def _episode(
    loop: DoggedLoop,
    gate: Gate,
    hgc: HumanGatedController | WatchingTeacher,
    start: Any,
    seed: int,
    max_ticks: int,
    schedule: Consolidation | None = None,
) -> dict[str, int]:
    """One tutelage episode on the task's game (its shooter, its referee); returns its
    tick counts and whether it succeeded."""
    env = loop.platform
    assert isinstance(env, TaskSoccer)
    loop.reset(seed=seed, start=start)
    gate.reset()
    hgc.set_enabled(False)
    demo = switches = 0
    for _ in range(max_ticks):
        pred = loop.predict()
        on = _gate_wants(gate, hgc, pred)
        if on != hgc.enabled:
            hgc.set_enabled(on)
            switches += 1
        decision = loop.decide(pred)
        learned = loop.learn(decision)
        demo += learned
        if schedule is not None:
            schedule.learned(learned)
        loop.apply(decision)
        if env.referee.outcome is not None:
            break
    success = int(env.referee.verdict()[0])
    return {"demonstration_ticks": demo, "switches": switches, "success": success}


def train_hgc(
    task: str,
    kind: str,
    seed: int = 0,
    *,
    locations: Sequence[int] | None = None,
    max_rounds: int = 4,
    episode_ticks: int = 1800,
    stop_share: float = 0.05,
    gate: Gate | str | None = None,
    learner: Learner | None = None,
    consolidate_every: int = CONSOLIDATE_EVERY,
    **overrides: Any,
) -> HGCResult:
    """Tutelage of a fresh learner by the task's HCC through a scripted gate.

    A learner with a consolidation step runs it after every ``consolidate_every``
    demonstrated pairs and when the teacher has let go for a while, as a live session's
    worker does (:class:`Consolidation`, the server's defaults; 0: never).

    ``gate`` is a gate object, or ``"confidence"`` (the default) / ``"correction"`` for
    one with its default settings. ``learner`` continues the tutelage of an already
    trained learner (e.g. one of the batch protocol) instead of a fresh one of ``kind``,
    which has the study's settings for ``task`` with their Human-Gated overrides
    (``TrainingSettings.hgc_config``) and then ``overrides``.
    """
    t = get_task(task)
    if max_rounds < 1 or episode_ticks < 1:
        raise ValueError("max_rounds and episode_ticks must be >= 1")
    chosen = choose_locations(locations)
    env = t.make_platform()
    if gate is None or isinstance(gate, str):
        name = gate or "confidence"
        if name not in GATES:
            raise ValueError(f"unknown gate {name!r}; known: {list(GATES)}")
        gate = CorrectionGate() if name == "correction" else ConfidenceGate()
    if learner is None:
        hgc_config = training_settings(task, kind).hgc_config
        learner = make_learner(task, kind, seed, **{**hgc_config, **overrides})
    hgc: HumanGatedController | WatchingTeacher
    if isinstance(gate, CorrectionGate):
        hgc = WatchingTeacher(t.make_controller())
    else:
        hgc = HumanGatedController(t.make_controller())
    loop = DoggedLoop(env, learner, hgc)
    schedule = Consolidation(learner, consolidate_every, CONSOLIDATE_IDLE_TICKS)
    rounds: list[dict[str, int]] = []
    t0 = time.perf_counter()
    for r in range(max_rounds):
        tally = {"round": r + 1, "ticks": 0, "demonstration_ticks": 0, "switches": 0, "wins": 0}
        for loc in chosen:
            i = loc.index
            start = t.start(loc)
            f0 = loop.frame
            ep = _episode(
                loop,
                gate,
                hgc,
                start,
                trial_seed(seed + HGC_SEED_OFFSET, i, r),
                episode_ticks,
                schedule,
            )
            tally["ticks"] += loop.frame - f0
            tally["demonstration_ticks"] += ep["demonstration_ticks"]
            tally["switches"] += ep["switches"]
            tally["wins"] += ep["success"]
        rounds.append(tally)
        if tally["demonstration_ticks"] < stop_share * tally["ticks"]:
            break
    gate_name = "correction" if isinstance(gate, CorrectionGate) else "confidence"
    return HGCResult(task, kind, seed, learner, rounds, time.perf_counter() - t0, gate_name)


def main(argv: Sequence[str] | None = None) -> int:
    ap = training_parser("python -m research.train_hgc", __doc__)
    ap.add_argument("--rounds", type=int, default=4, help="at most this many rounds")
    ap.add_argument("--episode-ticks", type=int, default=1800, help="ticks per episode at most")
    ap.add_argument("--gate", choices=list(GATES), default="confidence", help="scripted gate")
    add_output_args(ap)
    args = ap.parse_args(argv)
    try:
        res = train_hgc(
            args.task,
            args.learner,
            args.seed,
            locations=args.locations,
            max_rounds=args.rounds,
            episode_ticks=args.episode_ticks,
            gate=args.gate,
        )
    except ValueError as exc:
        ap.error(str(exc))
    out = res.summary()
    for r in res.rounds:
        print(
            f"round {r['round']}: {r['demonstration_ticks']}/{r['ticks']} ticks demonstrated, "
            f"{r['switches']} switches, {r['wins']} successes"
        )
    print(
        f"{args.learner} on {args.task}: {res.demonstration_ticks} demonstration ticks "
        f"({res.demonstration_ticks / 30:.0f} s) of {res.ticks}, {res.seconds:.1f} s wall"
    )
    return finish(args, res.learner, out)


if __name__ == "__main__":
    raise SystemExit(main())
