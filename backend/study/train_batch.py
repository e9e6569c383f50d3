"""Batch training (thesis §5.1): one HCC demonstration per start location, then train.

The hand-coded controller of the task runs one trial from each field-test location (with the
field test's placement and sensing noise, under a demonstration seed distinct from every
evaluation seed, so the learned policy is tested "with fresh noise"); every tick's
(perception, action) pair is kept. The pairs are scaled to [-1, 1] exactly as
:class:`~backend.loop.dogged.DoggedLoop` scales them, thinned per demonstrator FSM state
(:mod:`backend.study.hyperparams`), and given to the learner in recorded order, one update
per pair — the online learner sees the stream it would have seen live.

``python -m backend.study.train_batch --task ugs|mgs|goalie --learner sogp|roger|lwpr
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
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.controllers import make_controller
from backend.sim.field_test import TRIAL_TICKS, collect_demonstrations
from backend.study.hyperparams import training_settings
from backend.study.tasks import get_task
from backend.study.training_cli import add_output_args, finish, training_parser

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
) -> Demonstrations:
    """One HCC trial per location (field-test noise, seed ``seed``), every tick recorded."""
    t = get_task(task)
    t0 = time.perf_counter()
    X, Y, S = collect_demonstrations(
        lambda: make_controller(t.controller),
        t.field_task,
        locations=locations,
        trials_per_location=1,
        seed=seed,
        max_ticks=max_ticks,
    )
    return Demonstrations(task, X, Y, S, seed, time.perf_counter() - t0)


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
    klass = learner_class(kind)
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


def train_on(
    demos: Demonstrations,
    kind: str,
    seed: int,
    *,
    max_points_per_state: int | None = None,
    **overrides: Any,
) -> tuple[Learner, int, float]:
    """Train a fresh learner on (thinned) demonstrations; returns (learner, points, seconds)."""
    per = max_points_per_state or training_settings(demos.task, kind).max_points_per_state
    X, Y = demos.unit()
    idx = thin_per_state(demos.states, per)
    learner = make_learner(demos.task, kind, seed, **overrides)
    t0 = time.perf_counter()
    if len(idx):
        learner.update_many(X[idx], Y[idx])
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
    ap = training_parser("python -m backend.study.train_batch", __doc__)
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
