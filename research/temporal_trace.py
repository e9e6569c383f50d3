"""The temporal ROGER's expert sequence against the demonstrator's subtasks (issue 20, item 5).

``python -m research.temporal_trace [--task mgs] [--seed 0] [--location 5] [--out docs/img/]
[--switch-gate-power H] [--json]``

Trains the study's ``roger_temporal`` by the batch protocol (demonstrations under seed
``s + 1000``, :func:`~research.train_batch.train_on`), then runs two trials from one start
location and records, tick by tick, which of its experts is active:

* **Open loop** (the HCC drives, under seed ``s + 2000``): the learner predicts on every
  tick's perception without learning, its active expert tracked by its own online Viterbi
  pass; beside it the HCC's FSM state. This is the learned segmentation and switching on
  behaviour it was shown.
* **Closed loop** (the learner drives, the field test's trial under seed ``s``): its
  active expert, and the state of a *shadow* HCC fed the same perceptions (its state
  machine runs on them; its actions are discarded), to name the subtask the robot is in.

Experts are coloured by the subtask that supplied most of their training points, which only
this diagnostic reads (the learner is never given a label). Prints the share of ticks whose
active expert's colour matches the HCC's state, the number of expert switches per trial
against the HCC's, and the outcome; writes ``roger_temporal_trace_<task>.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from backend.sim.controllers import make_controller
from backend.sim.field_test import run_trial
from backend.sim.task import get_task, trial_seed
from research.learners.episodes import policy_for
from research.train_batch import (
    DEMO_SEED_OFFSET,
    HELDOUT_SEED_OFFSET,
    record_demonstrations,
    train_on,
    training_set,
)

KIND = "roger_temporal"
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


class _Tracking:
    """The learned policy (a new episode at the trial's start, as in the field test),
    recording the learner's active expert after every action."""

    def __init__(self, learner: Any) -> None:
        self.policy = policy_for(learner)
        self.learner = learner
        self.experts: list[int] = []

    def reset(self) -> None:
        self.policy.reset()

    def act(self, p: np.ndarray) -> np.ndarray:
        a = self.policy.act(p)
        self.experts.append(self.learner.active_expert())
        return a


def expert_subtasks(learner: Any, states: np.ndarray) -> dict[int, int]:
    """Each expert's (lineage's) plurality subtask among its training points (the best
    particle's window labels, in arrival order)."""
    p = learner.particles_[learner.best_particle()]
    lineage = {e.uid: e.lineage for e in p.experts}
    valid = np.flatnonzero((learner.win_t_ >= 0) & (learner.win_t_ < len(states)))
    votes: dict[int, Counter[int]] = {}
    for slot in valid:
        u = int(p.z[slot])
        if u in lineage:
            votes.setdefault(lineage[u], Counter())[int(states[learner.win_t_[slot]])] += 1
    return {k: c.most_common(1)[0][0] for k, c in votes.items()}


def trace(
    task: str, seed: int, location: int, switch_gate_power: float | None = None
) -> dict[str, Any]:
    demos = record_demonstrations(task, seed + DEMO_SEED_OFFSET)
    learner, n, secs = train_on(demos, KIND, seed)
    if switch_gate_power is not None:  # a prediction setting: no retraining needed
        update = {"switch_gate_power": switch_gate_power}
        learner.config = learner.config.model_copy(update=update)
    _, _, S = training_set(demos, KIND)
    colour = expert_subtasks(learner, S)
    names = make_controller(get_task(task).controller).states

    # Open loop: the HCC drives, the learner follows along.
    held = record_demonstrations(task, seed + HELDOUT_SEED_OFFSET, locations=[location])
    X, _ = held.unit()
    open_experts = []
    for x in X:
        learner.predict(x)
        open_experts.append(learner.active_expert())

    # Closed loop: the learner drives, a shadow HCC names the subtask.
    shadow = make_controller(get_task(task).controller)
    policy = _Tracking(learner)
    shadow_states: list[int] = []

    def record(p: np.ndarray, a: np.ndarray, pol: Any) -> None:
        shadow.act(p)
        shadow_states.append(names.index(shadow.state))

    shadow.reset()
    t = get_task(task)
    s = trial_seed(seed, location, 0)  # the field test's first trial at this location
    _, outcome, _ = run_trial(policy, t, t.start(location), s, recorder=record)

    def summary(experts: list[int], states: np.ndarray) -> dict[str, Any]:
        sub = np.array([colour.get(e, -1) for e in experts])
        return {
            "ticks": len(experts),
            "agreement": float(np.mean(sub == states)),
            "expert_switches": int(np.count_nonzero(np.diff(experts))),
            "subtask_switches": int(np.count_nonzero(np.diff(states))),
            "experts_used": len(set(experts)),
        }

    return {
        "task": task,
        "seed": seed,
        "location": location,
        "training_points": n,
        "train_seconds": round(secs, 1),
        "experts": len(colour),
        "expert_subtask": {str(k): names[v] for k, v in sorted(colour.items())},
        "open_loop": summary(open_experts, held.states),
        "closed_loop": {**summary(policy.experts, np.array(shadow_states)), "outcome": outcome},
        "_series": {
            "open": (open_experts, held.states.tolist()),
            "closed": (policy.experts, shadow_states),
            "colour": colour,
            "names": names,
        },
    }


def plot(res: dict[str, Any], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    s = res["_series"]
    colour, names = s["colour"], s["names"]
    fig, axes = plt.subplots(4, 1, figsize=(10.0, 4.0), sharex=False)
    rows = [
        ("HCC state (open loop)", s["open"][1], False),
        ("active expert (open loop)", s["open"][0], True),
        ("shadow HCC (closed loop)", s["closed"][1], False),
        ("active expert (closed loop)", s["closed"][0], True),
    ]
    for ax, (label, seq, is_expert) in zip(axes, rows, strict=True):
        sub = [colour.get(v, -1) for v in seq] if is_expert else list(seq)
        img = np.array([[COLOURS[v] if v >= 0 else "#cccccc" for v in sub]])
        rgb = np.array([[matplotlib.colors.to_rgb(c) for c in img[0]]])
        ax.imshow(rgb, aspect="auto", interpolation="nearest")
        if is_expert:  # expert boundaries as thin ticks
            cuts = np.flatnonzero(np.diff(seq)) + 0.5
            if len(seq) < 1000:  # on a long trial the cuts would hide the colours
                ax.vlines(cuts, -0.5, 0.5, colors="k", linewidth=0.3)
        ax.set_yticks([])
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
    axes[-1].set_xlabel("tick")
    fig.legend(
        handles=[Patch(color=COLOURS[i], label=n) for i, n in enumerate(names)],
        loc="upper right",
        ncol=len(names),
        fontsize=8,
    )
    c = res["closed_loop"]
    fig.suptitle(
        f"{res['task'].upper()} seed {res['seed']} location {res['location']}: "
        f"{res['experts']} experts; closed loop {c['outcome']}",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"roger_temporal_trace_{res['task']}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.temporal_trace", description=__doc__)
    ap.add_argument("--task", default="mgs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--location", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="directory for the PNG")
    ap.add_argument("--switch-gate-power", type=float, default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = trace(args.task, args.seed, args.location, args.switch_gate_power)
    if args.out is not None:
        print(f"wrote {plot(res, args.out)}")
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    for k in ("open_loop", "closed_loop"):
        print(f"{k}: {public[k]}")
    if args.json:
        print(json.dumps(public))
    return 0


if __name__ == "__main__":
    sys.exit(main())
