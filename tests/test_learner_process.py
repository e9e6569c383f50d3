"""A learner in a worker process behaves exactly like the same learner in-process: same
predictions after the same updates, snapshots, introspection; bad input is refused before
anything is sent; a dead worker is an error, not a hang."""

from __future__ import annotations

import numpy as np
import pytest

from backend.learners.base import LearnerInputError
from backend.learners.registry import learner_class
from backend.sessions.factory import SessionSpec, build_loop
from backend.sessions.learner_process import LearnerProcessError, ProcessLearner
from backend.sessions.snapshot import learner_from_bytes


@pytest.mark.parametrize(("kind", "params"), [("sogp", {}), ("roger", {"particles": 5})])
def test_same_predictions_as_in_process(kind: str, params: dict):
    klass = learner_class(kind)
    local = klass(3, 2, klass.Config(**params), seed=4)
    remote = ProcessLearner(klass(3, 2, klass.Config(**params), seed=4))
    try:
        rng = np.random.default_rng(0)
        X = rng.uniform(-1, 1, (40, 3))
        Y = np.stack([np.sin(2 * X[:, 0]), X[:, 1] * X[:, 2]], axis=1)
        for x, y in zip(X, Y, strict=True):
            p_local, c_local = local.predict(x)
            p_remote, c_remote = remote.predict(x)
            np.testing.assert_array_equal(p_local, p_remote)
            assert c_local == c_remote
            local.update(x, y)
            remote.update(x, y)
        assert remote.n_seen_ == local.n_seen_ == 40
        assert remote.introspect()["points_seen"] == 40
        copy = learner_from_bytes(remote.snapshot())
        probe = rng.uniform(-1, 1, 3)
        np.testing.assert_array_equal(copy.predict(probe)[0], local.predict(probe)[0])
        with pytest.raises(LearnerInputError):
            remote.update(np.full(3, np.nan), np.zeros(2))
        with pytest.raises(LearnerInputError):
            remote.predict(np.zeros(5))
        assert remote.n_seen_ == 40 and remote.update_errors == 0
    finally:
        remote.close()
    assert not remote.alive


def test_a_dead_worker_raises_instead_of_hanging():
    remote = ProcessLearner(learner_class("sogp")(1, 1))
    remote._proc.kill()
    remote._proc.join(10)
    with pytest.raises(LearnerProcessError):
        remote.predict(np.zeros(1))
    remote.close()


def test_loop_with_a_process_learner_matches_the_in_process_loop():
    spec = SessionSpec(platform="aibo", task="ugs", demonstrator="hcc", learner_kind="sogp")
    a, _, _ = build_loop(spec)
    b, _, _ = build_loop(spec, own_process=True)
    try:
        sa, sb = a.run(40), b.run(40)
        for x, y in zip(sa, sb, strict=True):
            np.testing.assert_array_equal(x.perception, y.perception)
            np.testing.assert_array_equal(x.learner_action, y.learner_action)
            np.testing.assert_array_equal(x.applied_action, y.applied_action)
            assert x.source == y.source
        assert b.learner.n_seen_ == a.learner.n_seen_ == 40
    finally:
        b.learner.close()
