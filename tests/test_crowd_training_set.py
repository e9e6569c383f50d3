"""The crowd trainer's pure parts: the bounded even sample of a stream, the training set of
each mode (weights, quotas, even draws) and the promotion gate."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from backend.crowd.gate import decide, wilson_interval, worse_beyond_noise
from backend.crowd.reliability import ReliabilityEstimate
from backend.crowd.sampler import EvenSample
from backend.crowd.training_set import (
    Mode,
    demonstrator_weights,
    quotas,
    select,
    training_indices,
)

REPO = Path(__file__).resolve().parents[1]


# -- EvenSample -------------------------------------------------------------------------------
@pytest.mark.parametrize("batch", [1, 7, 1000])
def test_the_even_sample_is_bounded_and_evenly_spread_over_the_whole_stream(batch: int):
    s = EvenSample(100, {"x": ((), np.int64), "v": ((2,), np.float32)})
    n = 10_000
    for start in range(0, n, batch):
        idx = np.arange(start, min(start + batch, n))
        s.add_many(x=idx, v=np.stack([idx, -idx], 1))
        assert len(s) <= 100  # never above the capacity once a batch is in
    x = s.arrays()["x"]
    assert s.seen == n
    assert 50 <= len(x) <= 100
    assert x[0] == 0 and np.all(np.diff(x) == s.stride)  # one stride: evenly spaced
    assert x[-1] >= n - s.stride  # up to the end of the stream
    assert np.array_equal(s.arrays()["v"][:, 1], -x)  # the columns stay together


def test_the_even_sample_keeps_a_short_stream_whole_and_checks_its_columns():
    s = EvenSample(10, {"x": ((), np.int64)})
    s.add_many(x=np.arange(6))
    assert s.arrays()["x"].tolist() == list(range(6)) and s.stride == 1
    with pytest.raises(ValueError, match="columns"):
        s.add_many(y=np.arange(3))
    with pytest.raises(ValueError, match="capacity"):
        EvenSample(1, {"x": ((), np.int64)})


# -- weights and quotas -----------------------------------------------------------------------
def _estimate(ids: list[int], reliability: list[float]) -> ReliabilityEstimate:
    r = np.array(reliability)
    n = np.full(len(ids), 4)
    return ReliabilityEstimate(np.array(ids), 0.01 / r, r, n, 1)


def test_weights_of_each_mode_and_of_a_demonstrator_without_an_estimate():
    est = _estimate([1, 2, 3], [1.0, 0.25, 0.1])
    who = np.array([1, 2, 3, 9])  # 9 had too few pairs to be judged
    assert demonstrator_weights("pooled", who, est) == {1: 1.0, 2: 1.0, 3: 1.0, 9: 1.0}
    assert demonstrator_weights("weighted", who, est) == {1: 1.0, 2: 0.25, 3: 0.1, 9: 0.0}
    assert demonstrator_weights("filtered", who, est, 0.2) == {1: 1.0, 2: 1.0, 3: 0.0, 9: 0.0}
    # nobody to judge against: every mode pools
    assert demonstrator_weights(Mode.FILTERED, who, None) == dict.fromkeys([1, 2, 3, 9], 1.0)
    with pytest.raises(ValueError):
        demonstrator_weights("best", who, est)
    with pytest.raises(ValueError, match="threshold"):
        demonstrator_weights("filtered", who, est, 0.0)


def test_quotas_keep_the_weighted_share_while_the_cap_does_not_bind():
    # 400 pairs each, weights 1, 0.25, 0.1: the reliable keep all, the others their share
    assert quotas(np.array([400, 400, 400]), np.array([1.0, 0.25, 0.1]), 10_000).tolist() == [
        400,
        100,
        40,
    ]
    # relative to the most reliable present: a crowd whose best is 0.5 still trains
    assert quotas(np.array([10, 10]), np.array([0.5, 0.25]), 100).tolist() == [10, 5]
    assert quotas(np.array([10, 10]), np.array([0.0, 0.0]), 100).tolist() == [0, 0]


def test_once_the_cap_binds_demonstrators_share_it_evenly_per_unit_of_weight():
    # a prolific demonstrator (10 000 pairs) does not crowd out two small ones
    q = quotas(np.array([10_000, 300, 200]), np.array([1.0, 1.0, 1.0]), 900)
    assert q.tolist() == [400, 300, 200]
    # weighted: the water level is per unit of weight
    q = quotas(np.array([10_000, 10_000, 10_000]), np.array([1.0, 0.5, 0.1]), 1600)
    assert q.sum() == 1600  # filled exactly (largest remainders)
    assert abs(q[1] / q[0] - 0.5) < 0.01 and abs(q[2] / q[0] - 0.1) < 0.01


def test_selection_is_evenly_spaced_per_demonstrator_and_in_logged_order():
    who = np.repeat([1, 2, 3], 4)
    est = _estimate([1, 2, 3], [1.0, 0.25, 0.1])
    assert training_indices("pooled", who, est, 100).tolist() == list(range(12))
    # capped at 3: one point each (the first of each), not three of the first demonstrator
    assert training_indices("pooled", who, est, 3).tolist() == [0, 4, 8]
    weighted = who[training_indices("weighted", who, est, 100)]
    assert np.sum(weighted == 1) == 4 and np.sum(weighted == 2) == 1 and np.sum(weighted == 3) == 0
    assert set(who[training_indices("filtered", who, est, 100, 0.2)]) == {1, 2}
    # interleaved rows: evenly spread over each demonstrator's own rows, sorted overall
    who = np.tile([5, 6], 50)
    idx = select(who, {5: 1.0, 6: 1.0}, 10)
    assert np.all(np.diff(idx) > 0)
    assert who[idx].tolist().count(5) == 5
    five = idx[who[idx] == 5]
    assert five[0] == 0 and five[-1] == 98  # first and last of demonstrator 5's rows


# -- the gate ---------------------------------------------------------------------------------
def test_wilson_bounds():
    lo, hi = wilson_interval(10, 13)
    assert 0.54 < lo < 0.55 and 0.90 < hi < 0.91
    assert wilson_interval(0, 13)[0] < 1e-12 and 0.17 < wilson_interval(0, 13)[1] < 0.18
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 3)


def test_the_gate_refuses_a_worse_version_and_lets_noise_through():
    assert decide((3, 13), None).promote  # the first version
    assert decide((9, 13), (10, 13)).promote  # one trial fewer: noise
    assert decide((13, 13), (10, 13)).promote  # better
    bad = decide((2, 13), (10, 13))  # a burst of bad demonstrations
    assert not bad.promote and bad.reason.startswith("worse")
    assert bad.candidate_upper is not None and bad.candidate_upper < 10 / 13
    assert not decide((0, 0), (1, 13)).promote  # a failed evaluation
    # more trials, less noise: the same rates are told apart
    assert decide((8, 13), (10, 13)).promote
    assert not decide((80, 130), (100, 130)).promote


def test_worse_beyond_the_noise_of_both_measurements():
    assert not worse_beyond_noise((11, 13), (13, 13))  # 2 trials fewer of 13: noise
    assert worse_beyond_noise((4, 13), (12, 13))
    assert worse_beyond_noise((80, 130), (100, 130))
    assert not worse_beyond_noise((13, 13), (4, 13))  # better is never worse
    assert not worse_beyond_noise((0, 13), (0, 13)) and not worse_beyond_noise((1, 0), (5, 13))


def test_the_pure_cores_import_no_database_web_or_session_code():
    # the trainer's edges (log, versions, scope, trainer, worker, process) do; these must not
    code = (
        "import sys\n"
        "import backend.crowd.sampler, backend.crowd.training_set, backend.crowd.gate\n"
        "import backend.crowd.pool, backend.crowd.build, backend.crowd.learning\n"
        "import backend.crowd.evaluation, backend.crowd.reliability\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sqlalchemy', 'fastapi')\n"
        "             or m.startswith(('backend.storage', 'backend.sessions', 'backend.api')))\n"
        "print(bad[:5]); raise SystemExit(bool(bad))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
