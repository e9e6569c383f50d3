"""The thesis' §5.3.2 evaluation of ROGER: meta-experts run under the HCC's transitioner.

The thesis did not field-test ROGER's own prediction on the multimap scorer. It assigned each
discovered expert to the demonstrator subtask that supplied the plurality of its training
points (the FSM state recorded during the demonstrations), pooled the points of the experts
assigned to each subtask, trained one *meta-expert* per subtask on them, and ran the
meta-experts under the hand-coded controller's transitioner: the HCC's state machine decides
which subtask is active on every tick (from the perception, including its trap timers and
mouth check), the meta-expert of that subtask produces the action. It reported 31 % success
(Table 5.1) and called the method a lower bound "that undoubtedly introduces errors".

This module is that protocol, kept apart from ROGER's own prediction (``roger`` row) as the
``roger_meta`` row of :mod:`research.evaluate_policy`. It needs the expert label of every
training point, i.e. a ROGER trained with ``window`` ≥ the number of training points (the
window keeps each particle's labels; see :mod:`research.hyperparams`).

A subtask to which no expert is assigned (every expert holding its points has a plurality of
another subtask) gets the points of the one expert that holds most of them, so every subtask
of the transitioner has a policy; the summary reports when that happened.

**Shared experts** (``min_share``, row ``roger_meta_shared``): the thesis called its
plurality mapping "just one method" and a lower bound. Plurality gives each expert to one
subtask, so the points a mixed expert holds of its minority subtasks are lost to them: a
seek expert holding the end of the approach and a hundred scoop ticks takes the scoop from
the trap's meta-expert, which the transitioner then runs on a scoop it has never seen. With
``min_share = f`` an expert also serves every subtask that supplied at least ``f`` of its
points (its plurality subtask always), so a meta-expert is trained on every expert that
holds a fair part of its subtask. The transitioner queries a meta-expert only in its own
subtask's states, so the extra points of other subtasks cost nothing where they act alike
(scoop and approach) and hurt where they do not (aim points in the kick's meta-expert). The
same labels, used the same way (ground truth maps experts to subtasks after training), only
many-to-many. ``SHARED_MIN_SHARE`` was chosen on tuning seeds, where it lifted the rate
from 27 % to 48 %; on the evaluation seeds the gain was within noise (docs/results.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.roger import ROGER
from backend.learners.sogp import SOGP, SOGPConfig
from backend.loop.policy import threshold_discrete
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.controllers.base import Controller
from research.hyperparams import training_settings


@dataclass
class MetaExperts:
    """One SOGP per demonstrator subtask, trained on the points of its assigned experts.

    Attributes
    ----------
    models : list of SOGP
        ``models[j]`` acts for FSM state ``j``.
    assignment : dict
        Expert uid (of ROGER's best particle) → its plurality subtask.
    points : list of int
        Training points of each meta-expert.
    borrowed : list of int
        Subtasks that had no expert of their own and took the largest holder of their points.
    """

    models: list[SOGP]
    assignment: dict[int, int]
    points: list[int]
    borrowed: list[int] = field(default_factory=list)
    serves: dict[int, set[int]] = field(default_factory=dict)
    """Shared experts only: expert uid → every subtask it serves (its plurality one too)."""

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "meta_points": self.points,
            "meta_borrowed": self.borrowed,
            "experts_per_subtask": [
                sum(1 for j in self.assignment.values() if j == k) for k in range(len(self.models))
            ],
        }
        if self.serves:
            out["shared_experts_per_subtask"] = [
                sum(1 for js in self.serves.values() if k in js) for k in range(len(self.models))
            ]
        return out


def expert_labels(learner: ROGER, n: int) -> np.ndarray:
    """Expert uid of each of the last ``n`` training points in ROGER's best particle, in
    arrival order (``ValueError`` if the window did not keep them all)."""
    t = learner.win_t_
    kept = np.flatnonzero(t >= max(0, learner.n_seen_ - n))
    if len(kept) < n:
        raise ValueError(
            f"ROGER's window holds {len(kept)} of the {n} training points: train it with "
            f"window >= {n} for the meta-expert protocol"
        )
    order = kept[np.argsort(t[kept])]
    return learner.particles_[learner.best_particle()].z[order].copy()


SHARED_MIN_SHARE = 0.1
"""An expert serves every subtask that supplied at least this share of its points (row
``roger_meta_shared``); chosen on tuning seeds 10–13 from 0.05, 0.1, 0.15, 0.2."""


def build_meta_experts(
    learner: ROGER,
    X: np.ndarray,
    Y: np.ndarray,
    states: np.ndarray,
    n_states: int,
    *,
    min_share: float | None = None,
    config: SOGPConfig | None = None,
) -> MetaExperts:
    """Group ROGER's experts by the plurality subtask of their points; one SOGP per subtask.

    Parameters
    ----------
    learner
        A ROGER trained on exactly ``(X, Y)`` in this order (unit-scaled pairs).
    X, Y, states
        The training pairs and the demonstrator's FSM state of each.
    n_states
        Number of subtasks of the transitioner.
    min_share
        ``None``: the thesis' plurality mapping (each expert serves one subtask). A share
        in (0, 1]: each expert also serves every subtask that supplied at least that share
        of its points (shared experts, see the module docstring).
    config
        The meta-experts' SOGP settings (default: those of ROGER's experts; the study's are
        :func:`meta_expert_config`).
    """
    if min_share is not None and not 0.0 < min_share <= 1.0:
        raise ValueError(f"min_share must be in (0, 1], got {min_share}")
    states = np.asarray(states, dtype=np.int64)
    labels = expert_labels(learner, len(X))
    assignment: dict[int, int] = {}
    serves: dict[int, set[int]] = {}
    for uid in np.unique(labels):
        counts = np.bincount(states[labels == uid], minlength=n_states)
        assignment[int(uid)] = int(np.argmax(counts))
        fair = [] if min_share is None else np.flatnonzero(counts >= min_share * counts.sum())
        serves[int(uid)] = {assignment[int(uid)], *(int(j) for j in fair)}
    members = [
        np.array(sorted(u for u, js in serves.items() if j in js), dtype=np.int64)
        for j in range(n_states)
    ]
    borrowed: list[int] = []
    for j in range(n_states):
        if len(members[j]) or not np.any(states == j):
            continue
        # No expert of its own: the expert holding most of subtask j's points acts for it.
        borrowed.append(j)
    models: list[SOGP] = []
    points: list[int] = []
    cfg = learner.gp_config_ if config is None else config
    for j in range(n_states):
        if j in borrowed:
            uids, counts = np.unique(labels[states == j], return_counts=True)
            rows = np.flatnonzero(labels == int(uids[np.argmax(counts)]))
        else:
            rows = np.flatnonzero(np.isin(labels, members[j]))
        gp = SOGP(learner.in_dim, learner.out_dim, cfg, seed=None)
        for r in rows:
            gp._update(X[r], Y[r])
        models.append(gp)
        points.append(len(rows))
    return MetaExperts(models, assignment, points, borrowed, serves if min_share else {})


def meta_expert_config(learner: ROGER, task: str) -> SOGPConfig:
    """The study's meta-expert settings for ``task``: ROGER's expert SOGP settings with the
    task's ``meta_config`` overrides (:mod:`research.hyperparams`)."""
    return learner.gp_config_.model_copy(update=training_settings(task, "roger").meta_config)


def subtask_experts(
    X: np.ndarray, Y: np.ndarray, states: np.ndarray, n_states: int, config: SOGPConfig
) -> MetaExperts:
    """Meta-experts of perfectly pure experts: one SOGP per subtask trained on exactly that
    subtask's points. The ceiling of the §5.3.2 protocol (what a ROGER whose experts never
    mix subtasks would give); a diagnostic, not a learner."""
    states = np.asarray(states, dtype=np.int64)
    models: list[SOGP] = []
    for j in range(n_states):
        gp = SOGP(X.shape[1], Y.shape[1], config, seed=None)
        for r in np.flatnonzero(states == j):
            gp._update(X[r], Y[r])
        models.append(gp)
    return MetaExperts(models, {}, [int(np.sum(states == j)) for j in range(n_states)])


class MetaExpertPolicy:
    """Meta-experts acting under a hand-coded controller's transitioner (§5.3.2).

    Every tick the HCC decides on the perception as usual (so its state machine, timers and
    transition tests run); its action is discarded and the meta-expert of the state it is in
    afterwards acts instead — the same labelling as the demonstrations, whose state is
    recorded after the HCC's decision.
    """

    def __init__(self, meta: MetaExperts, make_hcc: Callable[[], Controller]) -> None:
        self.meta = meta
        self.hcc = make_hcc()
        if len(self.hcc.states) != len(meta.models):
            raise ValueError(
                f"{len(meta.models)} meta-experts for a transitioner of {len(self.hcc.states)}"
            )
        self.name = "roger_meta"

    def reset(self) -> None:
        self.hcc.reset()

    def act(self, perception: np.ndarray) -> np.ndarray:
        p = AIBO_PERCEPTION.check(perception)
        self.hcc.act(p)
        gp = self.meta.models[self.hcc.state_index]
        y, _ = gp.predict_mean_var(AIBO_PERCEPTION.to_unit(p))
        if not np.all(np.isfinite(y)):
            return AIBO_ACTUATION.clip(np.zeros(len(AIBO_ACTUATION)))
        a = AIBO_ACTUATION.clip(AIBO_ACTUATION.from_unit(np.asarray(y, dtype=float)))
        return threshold_discrete(a, AIBO_ACTUATION)


__all__ = [
    "SHARED_MIN_SHARE",
    "MetaExpertPolicy",
    "MetaExperts",
    "build_meta_experts",
    "expert_labels",
    "meta_expert_config",
    "subtask_experts",
]
