"""Why the temporal ROGER stays in an expert: its gates against the demonstrations (issue 20).

``python -m research.gate_diagnosis [--task mgs] [--seed 2] [--location 11] [--first 150]
[--last 600] [--neighbours 20] [--switch-gate softmax|density] [--json]``

Trains the study's ``roger_temporal`` by the batch protocol, as
:mod:`research.temporal_trace` does, runs the field test's first closed-loop trial from
one start location and, over its ticks ``first`` ≤ t < ``last``, compares three readings of
"which subtask is the robot in":

* **the HCC's own rule**: the share of ticks on which the scorer's seek → trap condition
  holds (``BallApproach.at_ball``: the ball under the nose), and the ball's visibility;
* **the demonstrations**: the subtasks of the ``neighbours`` demonstrated inputs nearest to
  the robot's perception (each dimension scaled by its spread in the learner's window),
  pooled over every tenth tick;
* **the learner's gates**: the best gate log density among the experts of each subtask
  (median over the same ticks), the best of the scores its Viterbi step reads
  (``switch_gate``: the softmax's scaled likelihood, or the tempered density), and the
  subtask of the expert it answered with.

``--switch-gate`` overrides the study's setting (the softmax on the multimap scorer;
``density`` is the trial docs/results.md dissects).

Subtasks are the demonstrator's FSM states, read by this diagnostic only: an expert's is
the plurality of its training points' (:func:`research.temporal_trace.expert_subtasks`).
The learner is given no label. With ``--json`` the last line is one object.

Run it with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, as ``bench.soccer`` sets it) for
figures that repeat: with several, the summation order moves the trained gates by a few
nats from run to run. It cannot pin the threads itself: importing :mod:`research` loads
numpy first.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from typing import Any

import numpy as np

from backend.learners.roger_temporal import ROGERTemporal
from backend.sim.controllers import make_controller
from backend.sim.controllers.base import Percept
from backend.sim.controllers.subtasks import BallApproach
from backend.sim.field_test import run_trial
from backend.sim.task import get_task, trial_seed
from research.learners.episodes import policy_for
from research.temporal_trace import KIND, expert_subtasks
from research.train_batch import DEMO_SEED_OFFSET, record_demonstrations, train_on, training_set

EVERY = 10  # nearest neighbours on every tenth tick of the range


def _closed_loop(
    learner: ROGERTemporal, task: str, seed: int, location: int, last: int
) -> tuple[np.ndarray, np.ndarray, list[int], str]:
    """The trial's physical perceptions, the learner's unit inputs and its active expert,
    tick by tick, for its first ``last`` ticks."""
    policy = policy_for(learner)
    space = policy.perception
    perceptions: list[np.ndarray] = []
    experts: list[int] = []

    def record(p: np.ndarray, a: np.ndarray, pol: Any) -> None:
        perceptions.append(np.asarray(p, dtype=float))
        experts.append(learner.active_expert())

    t = get_task(task)
    _, outcome, _ = run_trial(
        policy,
        t,
        t.start(location),
        trial_seed(seed, location, 0),
        max_ticks=last,
        recorder=record,
    )
    units = np.array([space.to_unit(p) for p in perceptions])
    return np.array(perceptions), units, experts, outcome


def diagnose(
    task: str,
    seed: int,
    location: int,
    first: int,
    last: int,
    neighbours: int,
    switch_gate: str | None = None,
) -> dict[str, Any]:
    demos = record_demonstrations(task, seed + DEMO_SEED_OFFSET)
    overrides = {} if switch_gate is None else {"switch_gate": switch_gate}
    learner, n, _ = train_on(demos, KIND, seed, **overrides)
    assert isinstance(learner, ROGERTemporal)
    _, _, states = training_set(demos, KIND)
    names = make_controller(get_task(task).controller).states
    colour = expert_subtasks(learner, states)

    perceptions, units, experts, outcome = _closed_loop(learner, task, seed, location, last)
    span = slice(first, len(units))
    P, X, active = perceptions[span], units[span], experts[span]
    if len(X) == 0:
        raise ValueError(f"the trial ended before tick {first}")

    approach = BallApproach()
    seen = [Percept(p) for p in P]
    visible = [q.ball.visible for q in seen]

    # The demonstrations: the window's inputs and their subtasks.
    p = learner.particles_[learner.best_particle()]
    slots = np.flatnonzero((learner.win_t_ >= 0) & (learner.win_t_ < len(states)))
    WX = learner.win_X_[slots]
    labels = states[learner.win_t_[slots]].astype(int)
    spread = WX.std(axis=0) + 1e-12
    near: Counter[int] = Counter()
    for x in X[::EVERY]:
        d = np.sum(((WX - x) / spread) ** 2, axis=1)
        near.update(labels[np.argsort(d)[:neighbours]].tolist())

    # The gates: the best expert of each subtask, per tick.
    cols = np.array([colour.get(e.lineage, -1) for e in p.experts])
    best: dict[str, list[float]] = {names[c]: [] for c in sorted(set(cols.tolist())) if c >= 0}
    scored: dict[str, list[float]] = {name: [] for name in best}
    for x in X:
        g = learner._gate_rows(x)[p.rows]
        v = learner._switch_scores(x, p)
        for c, name in enumerate(names):
            if name in best:
                best[name].append(float(g[cols == c].max()))
                scored[name].append(float(v[cols == c].max()))
    answered = Counter(names[colour[e]] if e in colour else "none" for e in active)
    total_near = sum(near.values())
    return {
        "task": task,
        "seed": seed,
        "location": location,
        "ticks": [first, first + len(X) - 1],
        "training_points": n,
        "experts": len(p.experts),
        "outcome_by_last": outcome,
        "ball_visible_share": round(float(np.mean(visible)), 3),
        "hcc_trap_condition_share": round(float(np.mean([approach.at_ball(q) for q in seen])), 3),
        "neighbours": neighbours,
        "neighbour_subtasks": {names[c]: round(k / total_near, 3) for c, k in sorted(near.items())},
        "gate_best_median": {k: round(float(np.median(v)), 1) for k, v in best.items()},
        "switch_gate": learner.config.switch_gate,
        "switch_best_median": {k: round(float(np.median(v)), 2) for k, v in scored.items()},
        "answered_by": {k: round(v / len(active), 3) for k, v in answered.most_common()},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.gate_diagnosis", description=__doc__)
    # The seek → trap rule read here is the multimap scorer's.
    ap.add_argument("--task", default="mgs", choices=["mgs"])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--location", type=int, default=11, choices=range(1, 14))
    ap.add_argument("--first", type=int, default=150)
    ap.add_argument("--last", type=int, default=600)
    ap.add_argument("--neighbours", type=int, default=20)
    ap.add_argument(
        "--switch-gate", choices=["softmax", "density"], help="default: the study's setting"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not 0 <= args.first < args.last <= 100_000:
        ap.error("need 0 <= --first < --last <= 100000")
    if not 1 <= args.neighbours <= 1000:
        ap.error("--neighbours must be in 1..1000")
    res = diagnose(
        args.task, args.seed, args.location, args.first, args.last, args.neighbours,
        args.switch_gate,
    )  # fmt: skip
    for k, v in res.items():
        print(f"{k}: {v}")
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
