"""Small crowd policies for the shootout tests: a SOGP trained on the hand-coded
controller's demonstrations of a task (a few hundred pairs from a few locations), as the
crowd trainer would store one."""

from __future__ import annotations

import functools

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import learner_class
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.task import get_task, trial_seed

LOCATIONS = (1, 4, 7, 10, 13)


@functools.cache
def crowd_snapshot(task: str, ticks: int = 200) -> bytes:
    """The ``snapshot()`` of a SOGP taught by ``task``'s HCC (``ticks`` per location)."""
    t = get_task(task)
    X, Y = [], []
    for loc in LOCATIONS:
        env = t.make_platform()
        p = env.reset(seed=trial_seed(0, loc, 0), start=t.start(loc))
        c = t.make_controller()
        for _ in range(ticks):
            a = c.act(p)
            X.append(AIBO_PERCEPTION.to_unit(p))
            Y.append(AIBO_ACTUATION.to_unit(a))
            p = env.step(a)
    klass = learner_class("sogp")
    learner = klass(len(AIBO_PERCEPTION), len(AIBO_ACTUATION), klass.Config(), 0)
    learner.update_many(np.array(X), np.array(Y))
    return learner.snapshot()


def crowd_learner(task: str) -> Learner:
    from backend.sessions.snapshot import learner_from_bytes

    return learner_from_bytes(crowd_snapshot(task))


class Still:
    """A person who never touches the controls: the default controller's zero action."""

    def act(self, perception: np.ndarray) -> np.ndarray:
        return AIBO_ACTUATION.clip(np.zeros(len(AIBO_ACTUATION)))
