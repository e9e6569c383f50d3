"""Learner settings and training-set sizes for the soccer study, per task and learner kind.

The thesis trained SOGP with ``w = 0.1, σ0² = 0.1, β = 300`` and ROGER with ``α = 0.5,
κ0 = 0.1, Λ0 = I, β = 300, P = 10, w = 0.1, σ0² = 0.1`` (§5.1, §5.3). Our kernel divides the
exponent by the input dimension (``docs/learners.md``), so on the 24-D perception ``w`` is a
per-dimension scale of ``w · √24``; ``w = 0.2`` (≈ 1 unit per dimension) fitted the
demonstrations as well as 0.1 and generalised better from one shot per location (see
``docs/results.md``). LWPR uses wider receptive fields than the thesis' ``init_D = 100``,
which in 24-D makes nearly every point its own RF and memory grow with the data.

``max_points`` bounds the training set: demonstrations are thinned evenly per FSM state of
the demonstrator to at most that many points per state (the thesis used "only 1000 points
of each subtask" for ROGER, §5.3). The state index is only used for thinning; no learner
sees it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from backend.study.tasks import check_learner, get_task


@dataclass(frozen=True, slots=True)
class TrainingSettings:
    """How to train one learner kind on one task."""

    config: dict[str, Any] = field(default_factory=dict)
    max_points_per_state: int = 4000
    drop_motion_ticks: bool = False
    refine: dict[str, Any] | None = None
    """ROGER only: keyword arguments of :func:`backend.learners.roger_gibbs.refine_splits`,
    run once after training (split moves on the stored window); ``None`` skips it."""


_SETTINGS: dict[tuple[str, str], TrainingSettings] = {
    ("ugs", "sogp"): TrainingSettings({"w": 0.2}, 3000),
    ("mgs", "sogp"): TrainingSettings({"w": 0.2}, 4000, True),
    ("goalie", "sogp"): TrainingSettings({"w": 0.2}, 2000),
    ("ugs", "roger"): TrainingSettings({"w": 0.2, "sticky": 20.0}, 6000),
    ("mgs", "roger"): TrainingSettings(
        {
            "w": 0.2,
            "sticky": 20.0,
            "window": 8000,
            "lambda0": 0.01,
            "noise": 0.02,
            "max_experts": 40,
        },
        4000,
        True,
        {"gate_power": 0.1, "stay": 0.9, "max_experts": 80},
    ),
    ("goalie", "roger"): TrainingSettings({"w": 0.2, "sticky": 20.0}, 2000),
    ("ugs", "lwpr"): TrainingSettings({"init_D": 4.0, "w_gen": 0.2}, 1500),
    ("mgs", "lwpr"): TrainingSettings({"init_D": 4.0, "w_gen": 0.2}, 1000),
    ("goalie", "lwpr"): TrainingSettings({"init_D": 4.0, "w_gen": 0.2}, 1000),
}


def training_settings(task: str, kind: str) -> TrainingSettings:
    """The settings for learner ``kind`` on ``task`` (``ValueError`` for unknown names)."""
    get_task(task)
    check_learner(kind)
    return _SETTINGS[(task, kind)]
