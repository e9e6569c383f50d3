"""The study's temporal ROGER rows (issue 20, item 3): a row of every task, and a training
set chosen without reading a subtask label."""

from __future__ import annotations

import numpy as np

from research.evaluate_policy import default_rows
from research.hyperparams import training_settings
from research.tasks import TASKS
from research.train_batch import Demonstrations, training_indices


def _demos(task: str, states: np.ndarray) -> Demonstrations:
    n = len(states)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.5, 0.5, (n, 10))
    return Demonstrations(task, rng.uniform(0, 1, (n, 24)), acts, states, 0, 0.0, np.zeros(n, int))


def test_every_task_has_a_temporal_row() -> None:
    for task in TASKS:
        assert "roger_temporal" in default_rows(task)
        assert not training_settings(task, "roger_temporal").thin_by_state


def test_the_temporal_training_set_does_not_depend_on_the_subtask_labels() -> None:
    n = 30000
    rng = np.random.default_rng(1)
    a, b = rng.integers(0, 4, n), np.sort(rng.integers(0, 4, n))
    for task in ("ugs", "goalie"):
        ia = training_indices(_demos(task, a), "roger_temporal")
        np.testing.assert_array_equal(ia, training_indices(_demos(task, b), "roger_temporal"))
        assert np.all(np.diff(ia) > 0)  # in recorded order
        assert len(ia) == min(n, training_settings(task, "roger_temporal").max_points_per_state)
    # ROGER's own row thins per subtask: the labels change what it is trained on.
    assert not np.array_equal(
        training_indices(_demos("ugs", a), "roger"), training_indices(_demos("ugs", b), "roger")
    )
