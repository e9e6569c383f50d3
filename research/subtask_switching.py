"""The subtask switching study (thesis §5.2.2–§5.2.4, Table 5.2, Figures 5.8 and 5.10).

The multimap goal scorer fails under unimap regression because of the switch from ball
approach (BA) to trap (TR): on either side of it the robot sees nearly the same thing and
is told to do opposite things with its head. The thesis showed this in steps, and so does
this study:

1. **BA and TR learned separately** (SOGP and LWPR; 5-fold action MSE and confidence as in
   Figure 5.8, and closed-loop success for SOGP): each subtask alone is a function of the
   perception and is learnt.
2. **AQ learned as one task** (BA then TR, an FSM): the same learner, the same data, now with
   the transition inside — it fails, and the failure is the transition.
3. **Chained**: the separately learned BA and TR policies run under the hand-coded
   transitioner (AQ's FSM picks the subtask, the learned policies act) — the subtask
   policies were never the problem.
4. **AQ+** (§5.2.4 "Explicit state"): AQ with one more discrete dimension in the perception
   (the subtask being executed) and in the actuation (the subtask to execute next); the
   learned policy feeds its own predicted subtask back as the next tick's extra input, so it
   learns the subtask policies *and* the state evolution.
5. **Aliasing measured** (Figure 5.10 and eq. 5.1): the RBF similarity, under the study's
   kernel, of the inputs and of the outputs on either side of every BA → TR transition of
   the AQ demonstrations, and of the inputs once the explicit state is appended.

Every learned row is taught by two protocols (``PROTOCOLS``): **batch**, one HCC
demonstration per location, trained on afterwards; and **hgc**, Human-Gated tutelage as
the thesis taught AQ+ (§3.2.2, §5.2.4): the learner acts, the HCC runs alongside, and a
scripted :class:`~research.teacher_gate.CorrectionGate` hands control to the HCC
wherever the learner's action (and, for AQ+, its subtask) departs from the HCC's; only
those ticks are learned, online (:func:`tutor_subtask`, DAgger-style). AQ+ is learned once
per ``state_scales`` entry: the kernel width on its subtask input divided by that factor
(:func:`make_learner`), which sets how far apart the RBF kernel sees two subtasks.

Trials start from the 13 field-test locations (their placement noise, seeded as the field
test). BA succeeds when the ball stays under the nose (``BallApproach.at_ball``) for
``HOLD_TICKS``; TR, AQ, AQ+ and chained succeed when the ball stays trapped (the platform's
``ball_held``) for ``HOLD_TICKS``. A TR trial starts where the hand-coded BA stops at the
ball (that run is not part of the trial, nor of TR's demonstrations).

``python -m research.subtask_switching [--seeds 0 1 2] [--locations 1,5,9]
[--trials N] [--quick] [--no-mse] [--no-hgc] [--state-scales 1 4] [--hgc-rounds 4]
[--switch-up 0.3]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import learner_class
from backend.loop.policy import LearnedPolicy, threshold_discrete
from backend.sim.aibo import AiboSoccer
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.controllers.base import Controller, Percept
from backend.sim.controllers.subtasks import (
    AQ_PLUS_ACTUATION,
    AQ_PLUS_PERCEPTION,
    Acquire,
    AcquirePlus,
    BallApproach,
    Trap,
)
from backend.sim.evaluate import parse_locations
from backend.sim.field_test import (
    FIELD_TEST_CONFIG,
    Policy,
    Recorder,
    load_locations,
    trial_seed,
)
from research.hyperparams import training_settings
from research.teacher_gate import CorrectionGate
from research.train_hgc import RoundTotals
from research.tutored_policy import TutoredPolicy

TASKS: tuple[str, ...] = ("ba", "tr", "aq", "aq+")
"""The learned subtasks, in the order of the table (the chained row is built from BA, TR)."""
ROWS: tuple[str, ...] = ("ba", "tr", "aq", "chained", "aq+")
"""Rows of the closed-loop table."""
HOLD_TICKS = 15
"""Ticks the success condition must hold (half a second)."""
TRIAL_TICKS = 900
"""A subtask trial lasts at most 30 s (the full goal-scoring trial is 2.5 min)."""
PREROLL_TICKS = 1800
"""Longest hand-coded approach that sets up a TR trial."""
AFTER_SUCCESS_TICKS = 30
"""Demonstrations go on this long after success, so the policy also learns to stop."""
DEMO_SEED_OFFSET = 1000
"""Demonstrations for evaluation seed ``s`` are recorded under ``s + 1000`` (fresh noise)."""
HGC_SEED_OFFSET = 3000
"""Tutelage for evaluation seed ``s`` runs under ``s + 3000`` (as ``train_hgc``)."""
HGC_ROUNDS = 4
"""Tutelage rounds at most (one episode per location each)."""
HGC_STOP_SHARE = 0.05
"""Tutelage stops after a round in which the HCC acted on fewer than this share of ticks."""
MSE_FOLDS = 5
MSE_MAX_POINTS = 3000
"""Cross-validation data are thinned evenly to at most this many pairs (LWPR is slow)."""
MSE_LEARNERS: tuple[str, ...] = ("sogp", "lwpr")
"""Learners of the Figure 5.8 comparison."""


# -- trials -------------------------------------------------------------------------------


def _succeeded(task: str, env: AiboSoccer, perception: np.ndarray, ba: BallApproach) -> bool:
    if task == "ba":
        return ba.at_ball(Percept(perception))
    return bool(env.info()["ball_held"])


def _environment(location: int, seed: int, trial: int) -> tuple[AiboSoccer, np.ndarray, int]:
    locs = {loc.index: loc for loc in load_locations()}
    env = AiboSoccer(FIELD_TEST_CONFIG)
    s = trial_seed(seed, location, trial)
    p = env.reset(seed=s, start=locs[location].start)
    return env, p, s


def _approach(env: AiboSoccer, p: np.ndarray) -> np.ndarray | None:
    """Run the hand-coded BA until it stops at the ball; the perception there, or None."""
    ba = BallApproach()
    for _ in range(PREROLL_TICKS):
        if ba.at_ball(Percept(p)):
            return p
        p = env.step(ba.act(p))
    return None


def run_subtask_trial(
    policy: Policy,
    task: str,
    location: int,
    seed: int,
    trial: int = 0,
    *,
    max_ticks: int = TRIAL_TICKS,
    recorder: Recorder | None = None,
    after_success: int = 0,
) -> tuple[bool | None, int]:
    """One trial of ``task`` by ``policy`` from field-test ``location``.

    Returns ``(success, ticks)``; success is ``None`` when a TR trial could not be set up
    (the hand-coded approach never reached the ball). ``recorder(perception, action,
    policy)`` sees every tick; with ``after_success`` the trial goes on that many ticks
    after success (for demonstrations).
    """
    if task not in (*TASKS, "chained"):
        raise ValueError(f"unknown subtask task {task!r}; known: {[*TASKS, 'chained']}")
    env, p, _ = _environment(location, seed, trial)
    if task == "tr":
        start = _approach(env, p)
        if start is None:
            return None, 0
        p = start
    if hasattr(policy, "reset"):
        policy.reset()
    judge = BallApproach()
    held = 0
    for t in range(1, max_ticks + 1):
        a = np.asarray(policy.act(p), dtype=float)
        if recorder is not None:
            recorder(p, a, policy)
        p = env.step(a)
        held = held + 1 if _succeeded(task, env, p, judge) else 0
        if held >= HOLD_TICKS:
            for _ in range(after_success):
                a = np.asarray(policy.act(p), dtype=float)
                if recorder is not None:
                    recorder(p, a, policy)
                p = env.step(a)
            return True, t
    return False, max_ticks


# -- demonstrations -----------------------------------------------------------------------


def demonstrator(task: str) -> Controller:
    """The hand-coded controller of a subtask task (AQ+ is AQ with its state exposed)."""
    makers: dict[str, Callable[[], Controller]] = {
        "ba": BallApproach,
        "tr": Trap,
        "aq": Acquire,
        "aq+": AcquirePlus,
    }
    try:
        return makers[task]()
    except KeyError:
        raise ValueError(f"unknown subtask task {task!r}; known: {list(TASKS)}") from None


@dataclass
class SubtaskDemonstrations:
    """HCC pairs of one subtask task in physical units.

    ``states`` is the demonstrator's FSM state in effect for each tick's action (after its
    transition on that tick); ``before`` the state it was in when it perceived (AQ+ input).
    ``episode`` numbers the trials, so transitions are never counted across two of them.
    """

    task: str
    perceptions: np.ndarray
    actions: np.ndarray
    states: np.ndarray
    before: np.ndarray
    episode: np.ndarray
    successes: int = 0
    trials: int = 0

    def __len__(self) -> int:
        return len(self.perceptions)

    def learning_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """Inputs and targets in [-1, 1] as the learner sees them (AQ+: with the state)."""
        if self.task == "aq+":
            X = np.column_stack([self.perceptions, self.before])
            Y = np.column_stack([self.actions, self.states])
            return AQ_PLUS_PERCEPTION.to_unit(X), AQ_PLUS_ACTUATION.to_unit(Y)
        return AIBO_PERCEPTION.to_unit(self.perceptions), AIBO_ACTUATION.to_unit(self.actions)


class _Watched:
    """A demonstrator that remembers the FSM state it perceived in (AQ+'s input state)."""

    def __init__(self, hcc: Controller) -> None:
        self.hcc = hcc
        self.before = hcc.state_index

    def reset(self) -> None:
        self.hcc.reset()

    def act(self, perception: np.ndarray) -> np.ndarray:
        self.before = self.hcc.state_index
        return self.hcc.act(perception)


@dataclass
class _Recording:
    X: list[np.ndarray]
    Y: list[np.ndarray]
    S: list[int]
    B: list[int]
    E: list[int]
    episode: int

    def __call__(self, p: np.ndarray, a: np.ndarray, policy: _Watched) -> None:
        self.X.append(p.copy())
        self.Y.append(a.copy())
        self.S.append(policy.hcc.state_index)
        self.B.append(policy.before)
        self.E.append(self.episode)


def record_subtask(
    task: str, seed: int, locations: Sequence[int], *, max_ticks: int = TRIAL_TICKS
) -> SubtaskDemonstrations:
    """One HCC demonstration of ``task`` per location under ``seed`` (every tick kept)."""
    X: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    S: list[int] = []
    B: list[int] = []
    E: list[int] = []
    wins = trials = 0
    for ep, loc in enumerate(locations):
        hcc = _Watched(demonstrator(task))
        ok, _ = run_subtask_trial(
            hcc,
            task,
            loc,
            seed,
            max_ticks=max_ticks,
            recorder=_Recording(X, Y, S, B, E, ep),
            after_success=AFTER_SUCCESS_TICKS,
        )
        if ok is not None:
            trials += 1
            wins += bool(ok)
    return SubtaskDemonstrations(
        task,
        np.array(X).reshape(-1, len(AIBO_PERCEPTION)),
        np.array(Y).reshape(-1, len(AIBO_ACTUATION)),
        np.array(S, dtype=int),
        np.array(B, dtype=int),
        np.array(E, dtype=int),
        wins,
        trials,
    )


# -- learners and policies ----------------------------------------------------------------


def make_learner(
    kind: str, in_dim: int, out_dim: int, seed: int, *, state_scale: float = 1.0
) -> Learner:
    """A learner with the study's multimap-scorer settings (the subtasks are its parts).

    ``state_scale`` (SOGP only) divides the kernel width on the last input dimension, the
    explicit subtask of AQ+, by that factor: the same as multiplying that input by it. At 1
    two inputs one subtask apart (1 in [-1, 1] units) keep :func:`state_step_similarity`
    ≈ 0.61 of their similarity; at 4, 3e-4 (the subtasks are all but separate GPs).
    """
    klass = learner_class(kind)
    config = dict(training_settings("mgs", kind).config)
    if state_scale != 1.0:
        if kind != "sogp" or not state_scale > 0:
            raise ValueError("state_scale must be > 0, and is only for SOGP")
        w = float(config["w"])
        config["w"] = (w,) * (in_dim - 1) + (w / state_scale,)
    return klass(in_dim, out_dim, config=klass.Config(**config), seed=seed)


def state_step_similarity(state_scale: float, w: float, dim: int) -> float:
    """The kernel's similarity of two inputs that differ only by one subtask step."""
    return float(np.exp(-(state_scale**2) / (2 * w * w * dim)))


def _thin(n: int, most: int) -> np.ndarray:
    if n <= most:
        return np.arange(n)
    return np.linspace(0, n - 1, most).round().astype(int)


def train_subtask(
    demos: SubtaskDemonstrations, kind: str, seed: int, *, state_scale: float = 1.0
) -> Learner:
    """A learner trained online on the (thinned) demonstrations, in recorded order."""
    X, Y = demos.learning_pairs()
    idx = _thin(len(X), training_settings("mgs", kind).max_points_per_state)
    learner = make_learner(kind, X.shape[1], Y.shape[1], seed, state_scale=state_scale)
    if len(idx):
        learner.update_many(X[idx], Y[idx])
    return learner


SWITCH_UP = 0.3
"""How far above its current subtask AQ+'s regressed subtask must be to move to the next one;
chosen on tuning seeds 10-13 from 0.15, 0.2, 0.25, 0.3, 0.35, 0.5 (docs/results.md)."""


class StatefulPolicy:
    """AQ+'s learned controller: the subtask it predicted last tick is its extra input.

    Starts in subtask 0 (seek), like the FSM. It moves to the predicted subtask only when the
    learner's confidence is at least ``switch_confidence``: away from its data a GP's mean
    falls back to the prior, 0 in [-1, 1] units — subtask 1, the trap — so an unsure learner
    keeps the subtask it is in instead of trapping at nothing. The predicted subtask is read
    from the learner's raw output, not through the kick dimension's thresholds that
    :class:`~backend.loop.policy.LearnedPolicy` applies to the discrete actuation; the 10-D
    action goes through those as for every learned policy.

    The output is rounded to the nearest of 0, 1, 2, except that a move up to the next
    subtask needs the output only ``switch_up`` above the current one (``SWITCH_UP``, not
    0.5): the switch is a regression target aliased with the ticks before it, so at the
    switch's inputs the regressed subtask reaches ≈ 0.35, against ≈ 0.07 one tick earlier
    (docs/results.md), and rounding at 0.5 rarely switches. ``switch_up = 0.5`` is plain
    rounding.
    """

    name = "aq+"

    def __init__(
        self, learner: Learner, switch_confidence: float = 0.5, switch_up: float = SWITCH_UP
    ) -> None:
        if not 0.0 < switch_up <= 0.5:
            raise ValueError(f"switch_up must be in (0, 0.5], got {switch_up}")
        if (learner.in_dim, learner.out_dim) != (len(AQ_PLUS_PERCEPTION), len(AQ_PLUS_ACTUATION)):
            raise ValueError(
                f"an AQ+ policy needs a {len(AQ_PLUS_PERCEPTION)}->{len(AQ_PLUS_ACTUATION)} "
                f"learner, got {learner.in_dim}->{learner.out_dim}"
            )
        self.learner = learner
        self.switch_confidence = switch_confidence
        self.switch_up = switch_up
        self.state = 0
        self.last_confidence = 0.0

    def reset(self) -> None:
        self.state = 0
        self.last_confidence = 0.0

    def act(self, perception: np.ndarray) -> np.ndarray:
        x = AQ_PLUS_PERCEPTION.check(np.append(perception, float(self.state)))
        y, conf = self.learner.predict(AQ_PLUS_PERCEPTION.to_unit(x))
        y = np.asarray(y, dtype=float)
        if not np.all(np.isfinite(y)):
            self.last_confidence = 0.0
            return AIBO_ACTUATION.clip(np.zeros(len(AIBO_ACTUATION)))
        self.last_confidence = float(conf)
        out = AQ_PLUS_ACTUATION.from_unit(y)
        if conf >= self.switch_confidence:
            v = float(out[-1])
            state = int(np.clip(round(v), 0, 2))
            if state <= self.state < 2 and v - self.state >= self.switch_up:
                state = self.state + 1
            self.state = state
        return threshold_discrete(AIBO_ACTUATION.clip(out[:-1]), AIBO_ACTUATION)


class ChainedPolicy(Acquire):
    """Learned BA and TR under AQ's hand-coded transitioner (the FSM picks, they act).

    The FSM is :class:`~backend.sim.controllers.subtasks.Acquire`'s: seek until the ball is
    under the nose, then trap; a failed trap check goes back to seek. The trap's keyframe
    clock still runs (it times the check), but its commands are replaced by the learned
    TR policy's, as the seek's are by the learned BA policy's.
    """

    name = "chained"

    def __init__(self, ba: LearnedPolicy, tr: LearnedPolicy) -> None:
        super().__init__()
        self.ba, self.tr = ba, tr

    def decide(self, p: Percept) -> np.ndarray:
        super().decide(p)  # advances the FSM (and the trap's clock) exactly as AQ would
        learned = self.ba if self.state == "seek" else self.tr
        return learned.act(p.vector)


def learned_policy(task: str, learner: Learner, *, switch_up: float = SWITCH_UP) -> Policy:
    """The closed-loop controller of a learner trained on ``task``'s demonstrations
    (``switch_up``: AQ+'s switching threshold, :class:`StatefulPolicy`)."""
    if task == "aq+":
        return StatefulPolicy(learner, switch_up=switch_up)
    return LearnedPolicy(learner, name=task)


# -- HGC tutelage ------------------------------------------------------------------------


@dataclass
class Tutelage(RoundTotals):
    """A learner taught by HGC with corrections, and what it cost (per round)."""

    task: str
    learner: Learner
    rounds: list[dict[str, int]]


def tutor_subtask(
    task: str,
    seed: int,
    locations: Sequence[int],
    *,
    kind: str = "sogp",
    state_scale: float = 1.0,
    max_rounds: int = HGC_ROUNDS,
    stop_share: float = HGC_STOP_SHARE,
    gate: Callable[[], CorrectionGate] = CorrectionGate,
    max_ticks: int = TRIAL_TICKS,
    switch_up: float = SWITCH_UP,
) -> Tutelage:
    """HGC tutelage of a fresh learner on ``task`` (thesis §3.2.2, §5.2.4).

    Rounds of one episode per location (tutelage seed ``seed``; round ``r`` is trial ``r``),
    each a subtask trial (ends on success or after ``max_ticks``) driven by a
    :class:`~research.tutored_policy.TutoredPolicy`: the task's HCC takes over where
    the learner's action departs from its own and is learned there. Stops after the first
    round in which the HCC acted on fewer than ``stop_share`` of the ticks, or after
    ``max_rounds``. ``switch_up`` is AQ+'s switching threshold (:class:`StatefulPolicy`).
    """
    if max_rounds < 1:
        raise ValueError("max_rounds must be >= 1")
    plus = task == "aq+"
    perception = AQ_PLUS_PERCEPTION if plus else AIBO_PERCEPTION
    actuation = AQ_PLUS_ACTUATION if plus else AIBO_ACTUATION
    learner = make_learner(kind, len(perception), len(actuation), seed, state_scale=state_scale)
    rounds: list[dict[str, int]] = []
    for r in range(max_rounds):
        tally = {"round": r + 1, "ticks": 0, "demonstration_ticks": 0, "switches": 0, "wins": 0}
        for loc in locations:
            tutored = TutoredPolicy(
                demonstrator(task),
                learned_policy(task, learner, switch_up=switch_up),
                learner,
                perception,
                actuation,
                gate=gate(),
                explicit_state=plus,
            )
            ok, _ = run_subtask_trial(tutored, task, loc, seed, r, max_ticks=max_ticks)
            tally["ticks"] += tutored.ticks
            tally["demonstration_ticks"] += tutored.demonstration_ticks
            tally["switches"] += tutored.switches
            tally["wins"] += bool(ok)
        rounds.append(tally)
        if tally["demonstration_ticks"] < stop_share * tally["ticks"]:
            break
    return Tutelage(task, learner, rounds)


# -- measures ----------------------------------------------------------------------------


def rbf_similarity(a: np.ndarray, b: np.ndarray, w: float) -> float:
    """The study kernel's similarity (eq. 5.1 with our exponent divided by the dimension)."""
    d = a.shape[-1]
    return float(np.exp(-np.sum((a - b) ** 2) / (2 * w * w * d)))


def transition_aliasing(demos: SubtaskDemonstrations, w: float) -> dict[str, Any]:
    """Figure 5.10's measure over every seek → trap transition of AQ(+) demonstrations.

    For the last seek tick and the first trap tick: similarity of their inputs, of their
    outputs (the demonstrated actions), and of their inputs with the explicit subtask of the
    action appended (AQ+'s state after the switch, as thesis §5.2.4 compares them).
    Values are means over transitions, with the min and max.
    """
    X = AIBO_PERCEPTION.to_unit(demos.perceptions)
    Y = AIBO_ACTUATION.to_unit(demos.actions)
    S = demos.states
    idx = np.flatnonzero((S[1:] == 1) & (S[:-1] == 0) & (demos.episode[1:] == demos.episode[:-1]))
    # The subtask dimension scaled as AQ_PLUS_PERCEPTION scales it (0..2 -> -1..1).
    s_unit = S.astype(float) - 1.0
    inputs, outputs, with_state = [], [], []
    for i in idx:
        inputs.append(rbf_similarity(X[i], X[i + 1], w))
        outputs.append(rbf_similarity(Y[i], Y[i + 1], w))
        xa = np.append(X[i], s_unit[i])
        xb = np.append(X[i + 1], s_unit[i + 1])
        with_state.append(rbf_similarity(xa, xb, w))

    def stats(v: list[float]) -> dict[str, float] | None:
        if not v:
            return None
        return {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v))}

    return {
        "transitions": len(idx),
        "input_similarity": stats(inputs),
        "output_similarity": stats(outputs),
        "input_similarity_with_state": stats(with_state),
        "thesis": {"input": 0.9978, "output": 0.1295, "input_with_state": 0.4866},
    }


def cross_validated(
    demos: SubtaskDemonstrations, kind: str, seed: int, folds: int = MSE_FOLDS
) -> dict[str, float]:
    """Figure 5.8: action MSE and mean confidence on the training folds and held out.

    The data (thinned to ``MSE_MAX_POINTS``) are cut into ``folds`` contiguous blocks (so a
    held-out block is not interleaved with its neighbours' ticks); each learner trains on the
    others in recorded order. MSE is over the [-1, 1]-scaled action dimensions.
    """
    X, Y = demos.learning_pairs()
    idx = _thin(len(X), MSE_MAX_POINTS)
    X, Y = X[idx], Y[idx]
    if len(X) < folds:
        raise ValueError(f"{len(X)} pairs are too few for {folds} folds")
    blocks = np.array_split(np.arange(len(X)), folds)
    train_mse, test_mse, train_conf, test_conf = [], [], [], []
    for k, test in enumerate(blocks):
        train = np.concatenate([b for j, b in enumerate(blocks) if j != k])
        learner = make_learner(kind, X.shape[1], Y.shape[1], seed + k)
        learner.update_many(X[train], Y[train])
        for rows, mse, conf in ((train, train_mse, train_conf), (test, test_mse, test_conf)):
            pred, c = learner.predict_many(X[rows])
            mse.append(float(np.mean((pred - Y[rows]) ** 2)))
            conf.append(float(np.mean(c)))
    return {
        "train_mse": float(np.mean(train_mse)),
        "test_mse": float(np.mean(test_mse)),
        "test_mse_sd": float(np.std(test_mse)),
        "train_confidence": float(np.mean(train_conf)),
        "test_confidence": float(np.mean(test_conf)),
    }


# -- the study ----------------------------------------------------------------------------


@dataclass
class RowResult:
    """Closed-loop successes of one row for one seed."""

    successes: int = 0
    trials: int = 0
    per_location: dict[int, list[bool]] = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0


def _field_test(
    make: Callable[[], Policy], task: str, seed: int, locations: Sequence[int], trials: int
) -> RowResult:
    out = RowResult()
    for loc in locations:
        for k in range(trials):
            ok, _ = run_subtask_trial(make(), task, loc, seed, k)
            if ok is None:
                continue
            out.trials += 1
            out.successes += int(ok)
            out.per_location.setdefault(loc, []).append(bool(ok))
    return out


def scaled_row(scale: float) -> str:
    """The row name of AQ+ learned with ``state_scale`` (``"aq+"`` at 1)."""
    return "aq+" if scale == 1.0 else f"aq+x{scale:g}"


def _row_makers(
    learners: dict[str, Learner], switch_up: float = SWITCH_UP
) -> dict[str, tuple[Callable[[], Policy], Callable[[], Policy]]]:
    """Per row, fresh (HCC, learned) policies for each trial (``learners`` by row name;
    the chained row is built from ``"ba"`` and ``"tr"``)."""

    def pair(row: str) -> tuple[Callable[[], Policy], Callable[[], Policy]]:
        t = "aq+" if row.startswith("aq+") else row
        return (
            lambda: demonstrator(t),
            lambda: learned_policy(t, learners[row], switch_up=switch_up),
        )

    makers = {row: pair(row) for row in learners}
    makers["chained"] = (
        Acquire,
        lambda: ChainedPolicy(
            LearnedPolicy(learners["ba"], name="ba"), LearnedPolicy(learners["tr"], name="tr")
        ),
    )
    return makers


PROTOCOLS: tuple[str, ...] = ("batch", "hgc")
"""How the learner is taught: one HCC demonstration per location, or HGC tutelage."""


def run_study(
    seeds: Sequence[int] = (0, 1, 2),
    locations: Sequence[int] | None = None,
    trials: int = 1,
    *,
    mse: bool = True,
    hgc: bool = True,
    state_scales: Sequence[float] = (1.0, 4.0),
    hgc_rounds: int = HGC_ROUNDS,
    progress: Callable[[str], None] | None = None,
    switch_up: float = SWITCH_UP,
) -> dict[str, Any]:
    """The whole study. Per seed: record each task's demonstrations (seed + 1000) and train
    SOGP on them (protocol ``batch``); with ``hgc`` also teach a fresh SOGP per task by HGC
    tutelage (:func:`tutor_subtask`, seed + 3000; protocol ``hgc``); AQ+ is learned once
    per ``state_scales`` entry (rows :func:`scaled_row`). Then field-test the HCC and every
    learned policy (seed), and (``mse``) cross-validate SOGP and LWPR on the first seed's
    demonstrations. ``switch_up`` is AQ+'s switching threshold (:class:`StatefulPolicy`).
    Returns a JSON-ready summary (per-seed rates, mean ± sd, demonstration ticks, aliasing,
    MSE)."""
    if not 0.0 < switch_up <= 0.5:
        raise ValueError(f"switch_up must be in (0, 0.5], got {switch_up}")
    locs = list(locations) if locations is not None else [loc.index for loc in load_locations()]
    if trials < 1:
        raise ValueError("trials must be >= 1")
    scales = list(dict.fromkeys(float(g) for g in state_scales)) or [1.0]
    if any(not g > 0 for g in scales):
        raise ValueError("state scales must be > 0")
    if 1.0 not in scales:
        scales.insert(0, 1.0)
    protocols = PROTOCOLS if hgc else PROTOCOLS[:1]
    say = progress or (lambda _m: None)
    w = float(training_settings("mgs", "sogp").config["w"])
    rows = [*ROWS, *(scaled_row(g) for g in scales if g != 1.0)]
    who_all = ("hcc", *protocols)
    rates: dict[str, dict[str, list[float]]] = {r: {k: [] for k in who_all} for r in rows}
    counts: dict[str, dict[str, list[int]]] = {r: {k: [0, 0] for k in who_all} for r in rows}
    taught: dict[str, dict[str, list[int]]] = {r: {k: [] for k in protocols} for r in rows}
    cv: dict[str, dict[str, list[dict[str, float]]]] = {
        t: {k: [] for k in MSE_LEARNERS} for t in TASKS
    }
    aliasing: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def row_scale(row: str) -> float:
        return next(g for g in scales if scaled_row(g) == row)

    for seed in seeds:
        demos = {t: record_subtask(t, seed + DEMO_SEED_OFFSET, locs) for t in TASKS}
        say(f"seed {seed}: demonstrations " + ", ".join(f"{t} {len(d)}" for t, d in demos.items()))
        aliasing.append(transition_aliasing(demos["aq+"], w))
        learned: dict[str, dict[str, Learner]] = {k: {} for k in protocols}
        for row in rows:
            if row == "chained":
                continue
            task, scale = ("aq+", row_scale(row)) if row.startswith("aq+") else (row, 1.0)
            learned["batch"][row] = train_subtask(demos[task], "sogp", seed, state_scale=scale)
            taught[row]["batch"].append(len(demos[task]))
            if hgc:
                tu = tutor_subtask(
                    task,
                    seed + HGC_SEED_OFFSET,
                    locs,
                    state_scale=scale,
                    max_rounds=hgc_rounds,
                    switch_up=switch_up,
                )
                learned["hgc"][row] = tu.learner
                taught[row]["hgc"].append(tu.demonstration_ticks)
                say(
                    f"seed {seed}: {row} HGC {tu.demonstration_ticks}/{tu.ticks} ticks "
                    f"demonstrated in {len(tu.rounds)} rounds"
                )
        for k in protocols:
            taught["chained"][k].append(taught["ba"][k][-1] + taught["tr"][k][-1])
        makers = {k: _row_makers(learned[k], switch_up) for k in protocols}
        hcc_rate: dict[str, RowResult] = {}
        for row in rows:
            judged = "aq" if row == "chained" else ("aq+" if row.startswith("aq+") else row)
            # The HCC of every AQ+ row is the same controller on the same trials.
            hkey = "aq+" if row.startswith("aq+") else row
            if hkey not in hcc_rate:
                hcc_rate[hkey] = _field_test(makers["batch"][row][0], judged, seed, locs, trials)
            results = {"hcc": hcc_rate[hkey]}
            for k in protocols:
                results[k] = _field_test(makers[k][row][1], judged, seed, locs, trials)
            for k, res in results.items():
                rates[row][k].append(res.rate)
                counts[row][k][0] += res.successes
                counts[row][k][1] += res.trials
            say(
                f"seed {seed}: {row:8s} "
                + "  ".join(f"{k} {rates[row][k][-1]:.2f}" for k in who_all)
            )
        if mse and seed == seeds[0]:  # Figure 5.8 is one data set's folds; LWPR is slow
            for t in TASKS:
                for kind in MSE_LEARNERS:
                    cv[t][kind].append(cross_validated(demos[t], kind, seed))
            say(f"seed {seed}: cross-validation done")

    def summary(v: list[float]) -> dict[str, Any]:
        return {"mean": float(np.mean(v)), "sd": float(np.std(v)), "per_seed": v}

    out: dict[str, Any] = {
        "seeds": list(seeds),
        "locations": locs,
        "trials_per_location": trials,
        "protocols": list(protocols),
        "hgc_rounds": hgc_rounds,
        "switch_up": switch_up,
        "state_scales": {
            scaled_row(g): {"scale": g, "step_similarity": state_step_similarity(g, w, 25)}
            for g in scales
        },
        "success": {
            row: {
                who: {
                    **summary(rates[row][who]),
                    "successes": c[0],
                    "trials": c[1],
                    **({"demonstration_ticks": taught[row][who]} if who != "hcc" else {}),
                }
                for who, c in counts[row].items()
            }
            for row in rows
        },
        "aliasing": aliasing,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if mse:
        out["cross_validation"] = {
            t: {
                kind: {
                    key: float(np.mean([r[key] for r in runs]))
                    for key in ("train_mse", "test_mse", "train_confidence", "test_confidence")
                }
                for kind, runs in by_kind.items()
            }
            for t, by_kind in cv.items()
        }
    return out


def _row_label(row: str, res: dict[str, Any]) -> str:
    if row == "chained":
        return "BA → TR chained"
    if row.startswith("aq+"):
        g = res["state_scales"][row]
        return f"AQ+ (state ×{g['scale']:g}, step sim. {g['step_similarity']:.2g})"
    return row.upper()


def format_table(res: dict[str, Any]) -> str:
    """The closed-loop table and the aliasing figures as Markdown."""
    protocols = res.get("protocols", ["batch"])
    head = "| task | HCC % | " + " | ".join(
        f"SOGP {k} % (mean ± sd) | {k} demo ticks / seed" for k in protocols
    )
    lines = [head + " |", "|---|---|" + "---|---|" * len(protocols)]
    for row, by in res["success"].items():
        h = by["hcc"]
        cells = [_row_label(row, res), f"{100 * h['mean']:.0f} ({h['successes']}/{h['trials']})"]
        for k in protocols:
            s = by[k]
            cells.append(
                f"{100 * s['mean']:.0f} ± {100 * s['sd']:.0f} ({s['successes']}/{s['trials']})"
            )
            cells.append(f"{np.mean(s['demonstration_ticks']):.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    al = [a for a in res["aliasing"] if a["input_similarity"] is not None]
    if al:

        def m(key: str) -> float:
            return float(np.mean([a[key]["mean"] for a in al]))

        lines += [
            "",
            f"Seek → trap transitions: {sum(a['transitions'] for a in al)}; input similarity "
            f"{m('input_similarity'):.4f} (thesis 0.9978), output similarity "
            f"{m('output_similarity'):.4f} (0.1295), input with the explicit state "
            f"{m('input_similarity_with_state'):.4f} (0.4866).",
        ]
    if "cross_validation" in res:
        lines += [
            "",
            "| task | learner | train MSE | held-out MSE | train conf. | held-out conf. |",
        ]
        lines.append("|---|---|---|---|---|---|")
        for t, by_kind in res["cross_validation"].items():
            for kind, r in by_kind.items():
                lines.append(
                    f"| {t.upper()} | {kind.upper()} | {r['train_mse']:.4f} | "
                    f"{r['test_mse']:.4f} | {r['train_confidence']:.2f} | "
                    f"{r['test_confidence']:.2f} |"
                )
    return "\n".join(lines)


QUICK_LOCATIONS = (2, 5, 7, 10)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m research.subtask_switching",
        description="Subtask switching study (thesis §5.2.4): BA, TR, AQ, AQ+ and BA→TR "
        "chained, HCC vs SOGP taught in batch and by HGC tutelage, with the aliasing at "
        "the transition.",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--locations", type=str, default=None, help="e.g. 1,5,9 (default: all 13)")
    ap.add_argument("--trials", type=int, default=1, help="trials per location and seed")
    ap.add_argument("--quick", action="store_true", help=f"locations {QUICK_LOCATIONS}, 1 seed")
    ap.add_argument("--no-mse", action="store_true", help="skip the 5-fold MSE (LWPR is slow)")
    ap.add_argument("--no-hgc", action="store_true", help="batch protocol only")
    ap.add_argument(
        "--state-scales",
        type=float,
        nargs="+",
        default=[1.0, 4.0],
        help="AQ+ is learned once per scale of its subtask input (1 is always included)",
    )
    ap.add_argument("--hgc-rounds", type=int, default=HGC_ROUNDS, help="tutelage rounds at most")
    ap.add_argument(
        "--switch-up",
        type=float,
        default=SWITCH_UP,
        help=f"AQ+ moves up a subtask this far above its current one (default {SWITCH_UP}; "
        "0.5 is plain rounding)",
    )
    ap.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = ap.parse_args(argv)
    try:
        locations = parse_locations(args.locations) if args.locations else None
        seeds = args.seeds
        if args.quick:
            locations = locations or list(QUICK_LOCATIONS)
            seeds = seeds[:1]
        if args.trials < 1:
            raise ValueError("--trials must be >= 1")
        if args.hgc_rounds < 1:
            raise ValueError("--hgc-rounds must be >= 1")
        if any(not g > 0 for g in args.state_scales):
            raise ValueError("--state-scales must be > 0")
        if not 0.0 < args.switch_up <= 0.5:
            raise ValueError("--switch-up must be in (0, 0.5]")
    except (ValueError, argparse.ArgumentTypeError) as exc:
        ap.error(str(exc))
    res = run_study(
        seeds,
        locations,
        args.trials,
        mse=not args.no_mse,
        hgc=not args.no_hgc,
        state_scales=args.state_scales,
        hgc_rounds=args.hgc_rounds,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
        switch_up=args.switch_up,
    )
    print(format_table(res))
    if args.json:
        print(json.dumps(res, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "PROTOCOLS",
    "ROWS",
    "TASKS",
    "ChainedPolicy",
    "StatefulPolicy",
    "SubtaskDemonstrations",
    "Tutelage",
    "cross_validated",
    "demonstrator",
    "make_learner",
    "record_subtask",
    "run_study",
    "run_subtask_trial",
    "scaled_row",
    "state_step_similarity",
    "transition_aliasing",
    "tutor_subtask",
]
