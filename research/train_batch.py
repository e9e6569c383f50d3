"""Batch training (thesis §5.1): one HCC demonstration per start location, then train.

The hand-coded controller of the task runs one trial from each field-test location (with the
field test's placement and sensing noise, under a demonstration seed distinct from every
evaluation seed, so the learned policy is tested "with fresh noise"); every tick's
(perception, action) pair is kept. The pairs are scaled to [-1, 1] exactly as
:class:`~backend.loop.dogged.DoggedLoop` scales them, thinned per demonstrator FSM state
(:mod:`research.hyperparams`), and given to the learner in recorded order, one update
per pair — the online learner sees the stream it would have seen live.

``python -m research.train_batch --task ugs|mgs|goalie --learner sogp|roger|lwpr
[--seed S] [--locations 1,2,..] [--save model.npz] [--evaluate] [--trials N] [--json]``
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import learner_class
from backend.learners.roger import ROGER
from backend.learners.roger_temporal import ROGERTemporal
from backend.learners.split_refinement import refine_splits
from backend.sim.aibo import MOTION_TICKS, motion_for
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from backend.sim.controllers import make_controller
from backend.sim.field_test import TRIAL_TICKS, run_field_test
from research.consolidation_schedule import CONSOLIDATE_IDLE_TICKS, Consolidation
from research.hyperparams import training_settings
from research.learners.prev_action import RESEARCH_KINDS, SOGPPrevAction
from research.tasks import get_task
from research.training_cli import add_output_args, finish, training_parser

DEMO_SEED_OFFSET = 1000
"""Demonstrations for evaluation seed ``s`` are recorded under seed ``s + 1000``."""
HELDOUT_SEED_OFFSET = 2000
"""Held-out demonstrations (for the action MSE) are recorded under seed ``s + 2000``."""


@dataclass(frozen=True)
class Demonstrations:
    """Recorded HCC pairs in physical units, with the demonstrator's FSM state per tick."""

    task: str
    perceptions: np.ndarray  # (n, 24)
    actions: np.ndarray  # (n, 10)
    states: np.ndarray  # (n,) int
    seed: int
    seconds: float
    episodes: np.ndarray | None = None  # (n,) int: the trial each tick belongs to

    def __len__(self) -> int:
        return len(self.perceptions)

    def unit(self) -> tuple[np.ndarray, np.ndarray]:
        """Perceptions and actions scaled to [-1, 1] (what the learner sees)."""
        return AIBO_PERCEPTION.to_unit(self.perceptions), AIBO_ACTUATION.to_unit(self.actions)


def record_demonstrations(
    task: str,
    seed: int,
    *,
    locations: Sequence[int] | None = None,
    max_ticks: int = TRIAL_TICKS,
    demonstrator: str | None = None,
) -> Demonstrations:
    """One HCC trial per location (field-test noise, seed ``seed``), every tick recorded.

    ``demonstrator`` names a controller to demonstrate instead of the task's HCC; it must
    have the same FSM states (``mgs_hold`` for ``mgs``: the same robot behaviour, the kick
    held while its motion plays), else ``ValueError``.
    """
    t = get_task(task)
    controller = t.controller if demonstrator is None else demonstrator
    if make_controller(controller).states != make_controller(t.controller).states:
        raise ValueError(
            f"demonstrator {controller!r} does not have the FSM states of {t.controller!r}"
        )
    t0 = time.perf_counter()
    X: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    S: list[int] = []
    E: list[int] = []
    trial: dict[int, int] = {}  # a fresh controller per trial: its id numbers the trial

    def rec(p: np.ndarray, a: np.ndarray, policy: Any) -> None:
        X.append(p.copy())
        Y.append(a.copy())
        S.append(int(getattr(policy, "state_index", 0)))
        E.append(trial.setdefault(id(policy), len(trial)))

    run_field_test(
        lambda: make_controller(controller),
        t.game,
        1,
        seed,
        locations=locations,
        max_ticks=max_ticks,
        recorder=rec,
    )
    return Demonstrations(
        task,
        np.array(X).reshape(-1, len(AIBO_PERCEPTION)),
        np.array(Y).reshape(-1, len(AIBO_ACTUATION)),
        np.array(S, dtype=np.int64),
        seed,
        time.perf_counter() - t0,
        np.array(E, dtype=np.int64),
    )


def commanded_ticks(actions: np.ndarray, episodes: np.ndarray | None = None) -> np.ndarray:
    """Mask of the ticks whose command the robot executed or held (physical-unit actions).

    A kick (``kick > 0.5``) or block (``< -0.5``) starts a pre-recorded motion that ignores
    every command for the next ``KICK_TICKS − 1`` (``BLOCK_TICKS − 1``) ticks
    (:mod:`backend.sim.aibo`); what the demonstrator sent then is no demonstration of its
    policy, unless it held the motion's own command (``mgs_hold``: "kick 1" throughout),
    which agrees with the tick that started it and is kept. The MGS kicks on one tick and
    then stands with kick 0 while the motion plays, so keeping those ticks teaches a learner
    "ball held, goal centred: kick 0" fourteen times for every "kick 1". A new episode
    (trial) ends any motion.
    """
    a = np.asarray(actions, dtype=float)
    ep = np.zeros(len(a), dtype=np.int64) if episodes is None else np.asarray(episodes)
    ok = np.ones(len(a), dtype=bool)
    busy_until, busy_ep, busy_motion = -1, -1, None
    for i, v in enumerate(a[:, KICK_INDEX]):
        motion = motion_for(float(v))
        if ep[i] == busy_ep and i <= busy_until:
            ok[i] = motion == busy_motion
            continue
        if motion is not None:
            busy_until, busy_ep, busy_motion = i + MOTION_TICKS[motion] - 1, ep[i], motion
    return ok


def thin_per_state(states: np.ndarray, per_state: int) -> np.ndarray:
    """Sorted indices keeping at most ``per_state`` evenly spaced ticks of each FSM state.

    Keeping the ticks evenly spread over each state's occurrences (rather than its first
    ones) keeps every location's demonstration represented.
    """
    if per_state < 1:
        raise ValueError("per_state must be >= 1")
    keep: list[np.ndarray] = []
    for s in np.unique(states):
        idx = np.flatnonzero(states == s)
        if len(idx) > per_state:
            idx = idx[np.linspace(0, len(idx) - 1, per_state).round().astype(int)]
        keep.append(idx)
    return np.sort(np.concatenate(keep)) if keep else np.zeros(0, dtype=int)


def make_learner(task: str, kind: str, seed: int, **overrides: Any) -> Learner:
    """A fresh learner of ``kind`` with the study's settings for ``task`` (24 → 10)."""
    cfg = {**training_settings(task, kind).config, **overrides}
    klass = RESEARCH_KINDS.get(kind) or learner_class(kind)
    return klass(len(AIBO_PERCEPTION), len(AIBO_ACTUATION), config=klass.Config(**cfg), seed=seed)


@dataclass
class BatchResult:
    """A learner trained by the batch protocol, with what it cost."""

    task: str
    kind: str
    seed: int
    learner: Learner
    demonstration_ticks: int
    training_points: int
    record_seconds: float
    train_seconds: float

    def summary(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "protocol": "batch",
            "task": self.task,
            "learner": self.kind,
            "seed": self.seed,
            "demonstration_ticks": self.demonstration_ticks,
            "training_points": self.training_points,
            "record_seconds": round(self.record_seconds, 2),
            "train_seconds": round(self.train_seconds, 2),
        }
        d.update(learner_facts(self.learner))
        return d


def learner_facts(learner: Learner) -> dict[str, Any]:
    """Size facts of a trained learner: ROGER's experts, SOGP's basis vectors, LWPR's RFs."""
    info = learner.introspect()
    out: dict[str, Any] = {"memory_bytes": int(info.get("memory_bytes", 0))}
    if "distinct_experts" in info:
        out["experts"] = len(info["points_per_expert"])  # of the particle that predicts
        out["distinct_experts"] = int(info["distinct_experts"])
    if "basis_vectors" in info and not isinstance(info["basis_vectors"], list):
        out["basis_vectors"] = int(info["basis_vectors"])
    if hasattr(learner, "num_rfs"):
        out["receptive_fields"] = int(sum(learner.num_rfs()))
    return out


def training_indices(demos: Demonstrations, kind: str) -> np.ndarray:
    """Indices of the demonstration ticks a learner of ``kind`` is trained on, in order:
    the commanded ticks (if the task's settings drop motion ticks), thinned per FSM state."""
    settings = training_settings(demos.task, kind)
    keep = np.arange(len(demos))
    if settings.drop_motion_ticks:
        keep = np.flatnonzero(commanded_ticks(demos.actions, demos.episodes))
    if not settings.thin_by_state:  # evenly over the stream: no subtask label read
        n = settings.max_points_per_state
        if len(keep) > n:
            keep = keep[np.unique(np.linspace(0, len(keep) - 1, n).round().astype(int))]
        return keep
    return keep[thin_per_state(demos.states[keep], settings.max_points_per_state)]


def training_set(demos: Demonstrations, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit-scaled inputs, targets and FSM states a learner of ``kind`` is trained on,
    in order (:func:`training_indices`): what the meta-experts of a batch ROGER are built
    from."""
    X, Y = demos.unit()
    idx = training_indices(demos, kind)
    return X[idx], Y[idx], demos.states[idx]


def train_on(
    demos: Demonstrations,
    kind: str,
    seed: int,
    *,
    max_points_per_state: int | None = None,
    **overrides: Any,
) -> tuple[Learner, int, float]:
    """Train a fresh learner on (thinned) demonstrations; returns (learner, points, seconds).

    A ROGER whose task settings name a ``refine`` is refined after training
    (:func:`~backend.learners.split_refinement.refine_splits`), and a learner with a
    consolidation step runs it (:meth:`~backend.learners.base.Learner.consolidate`) once
    at the end, or on a live session's schedule (``consolidate_every``); the seconds
    include them."""
    X, Y = demos.unit()
    settings = training_settings(demos.task, kind)
    if max_points_per_state is None:
        idx = training_indices(demos, kind)
    else:
        idx = thin_per_state(demos.states, max_points_per_state)
    learner = make_learner(demos.task, kind, seed, **overrides)
    t0 = time.perf_counter()
    if len(idx) and isinstance(learner, SOGPPrevAction):
        # each kept tick with the action recorded before it, not the previous kept tick's
        learner.update_demonstrations(X, Y, demos.episodes, idx)
    elif len(idx) and learner.consolidates and settings.consolidate_every:
        plan = Consolidation(learner, settings.consolidate_every, CONSOLIDATE_IDLE_TICKS)
        for i in idx:
            learner.update(X[i], Y[i])
            plan.learned(1)
        plan.finish()
    elif len(idx):
        learner.update_many(X[idx], Y[idx])
        if settings.refine is not None and isinstance(learner, ROGER):
            refine_splits(learner, **settings.refine)
            if isinstance(learner, ROGERTemporal):  # its transitions follow the new labels
                learner.recount_transitions()
        if learner.consolidates:
            learner.consolidate()
    return learner, len(idx), time.perf_counter() - t0


def train_batch(
    task: str,
    kind: str,
    seed: int = 0,
    *,
    locations: Sequence[int] | None = None,
    demos: Demonstrations | None = None,
    max_ticks: int = TRIAL_TICKS,
    max_points_per_state: int | None = None,
) -> BatchResult:
    """The batch protocol for evaluation seed ``seed``: record (unless ``demos`` is given)
    one demonstration per location under seed ``seed + DEMO_SEED_OFFSET``, then train."""
    if demos is None:
        demos = record_demonstrations(
            task, seed + DEMO_SEED_OFFSET, locations=locations, max_ticks=max_ticks
        )
    elif demos.task != task:
        raise ValueError(f"demonstrations are of {demos.task!r}, not {task!r}")
    learner, n, secs = train_on(demos, kind, seed, max_points_per_state=max_points_per_state)
    return BatchResult(task, kind, seed, learner, len(demos), n, demos.seconds, secs)


def main(argv: Sequence[str] | None = None) -> int:
    ap = training_parser("python -m research.train_batch", __doc__)
    add_output_args(ap)
    args = ap.parse_args(argv)
    try:
        res = train_batch(args.task, args.learner, args.seed, locations=args.locations)
    except ValueError as exc:
        ap.error(str(exc))
    out = res.summary()
    print(
        f"{args.learner} on {args.task}: {res.demonstration_ticks} demonstration ticks "
        f"({res.record_seconds:.1f} s), trained on {res.training_points} in "
        f"{res.train_seconds:.1f} s; {learner_facts(res.learner)}"
    )
    return finish(args, res.learner, out)


if __name__ == "__main__":
    raise SystemExit(main())
