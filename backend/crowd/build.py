"""One rebuild of a crowd policy from the pairs a scope's pool holds: estimate each
demonstrator's reliability from the data, weigh or filter them, draw the capped training
set and train a fresh learner on it, in logged order.

Who is judged: demonstrators with at least ``min_pairs`` pairs held (about a second of
play at 30 Hz); with fewer than two of them there is nothing to judge against and the
version is pooled (``applied_mode``). The estimate uses each judged demonstrator's held
pairs, at most ``max_per_demonstrator`` of them (:func:`estimate_reliability`).

Pure numpy and the learner: no database, no asyncio (the trainer runs it in its own
process).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.crowd.learning import LearnerSpec, make_learner, train
from backend.crowd.pool import HeldPairs
from backend.crowd.reliability import ReliabilityEstimate, estimate_reliability
from backend.crowd.training_set import Mode, demonstrator_weights, select
from backend.learners.base import Learner
from backend.sim.spaces import Space


@dataclass
class Built:
    """A trained version, with everything its lineage row records."""

    learner: Learner
    applied_mode: Mode
    estimate: ReliabilityEstimate | None
    weights: dict[int, float]
    indices: np.ndarray
    demonstrators: list[dict[str, Any]]
    train_seconds: float

    @property
    def training_points(self) -> int:
        return len(self.indices)


def build(
    pairs: HeldPairs,
    seen: dict[int, int],
    spec: LearnerSpec,
    perception: Space,
    actuation: Space,
    *,
    mode: Mode | str,
    threshold: float,
    min_pairs: int = 30,
    seed: int = 0,
    centers: int = 200,
    max_per_demonstrator: int = 4000,
) -> Built:
    """Train one version (module docstring). ``seen`` is each demonstrator's count of all
    pairs in the scope (recorded beside what was held and used)."""
    mode = Mode(mode)
    X = perception.to_unit(pairs.perceptions.astype(float))
    Y = actuation.to_unit(pairs.actions.astype(float))
    users = pairs.users
    ids, held = np.unique(users, return_counts=True)
    judged = ids[held >= min_pairs]
    estimate = None
    if len(judged) >= 2:
        keep = np.isin(users, judged)
        estimate = estimate_reliability(
            X[keep],
            Y[keep],
            users[keep],
            centers=centers,
            max_per_demonstrator=max_per_demonstrator,
            seed=seed,
        )
    applied = mode if estimate is not None else Mode.POOLED
    weights = demonstrator_weights(applied, users, estimate, threshold)
    idx = select(users, weights, spec.max_points)
    learner = make_learner(spec, len(perception), len(actuation), seed)
    seconds = train(learner, X[idx], Y[idx])
    used_ids, used_n = np.unique(users[idx], return_counts=True)
    used = {int(u): int(n) for u, n in zip(used_ids, used_n, strict=True)}
    judged_rows = {} if estimate is None else estimate.to_dict()
    rows = []
    for u, h in zip(ids, held, strict=True):
        est = judged_rows.get(str(int(u)), {})
        rows.append(
            {
                "user_id": int(u),
                "pairs": int(seen.get(int(u), h)),
                "held": int(h),
                "used": used.get(int(u), 0),
                "weight": round(float(weights.get(int(u), 0.0)), 4),
                "reliability": est.get("reliability"),
                "noise_var": est.get("noise_var"),
            }
        )
    return Built(learner, applied, estimate, weights, idx, rows, seconds)
