"""bench.growth: the chunked stream is the region-dwelling one, the sizes are as documented
and the JSON summary says what it measured."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import growth


def test_checkpoints_are_one_and_three_per_decade() -> None:
    assert growth.checkpoints(1_000_000) == [
        1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000
    ]  # fmt: skip
    assert growth.checkpoints(5_000) == [1_000, 3_000, 5_000]
    assert growth.checkpoints(10) == [10]


def test_chunked_stream_dwells_and_is_deterministic() -> None:
    a, b = growth.ChunkedStream(7, seed=3), growth.ChunkedStream(7, seed=3)
    X1, Y1 = a.next(700)
    X2, Y2 = a.next(1300)
    Xb, Yb = b.next(700)
    np.testing.assert_array_equal(X1, Xb)
    np.testing.assert_array_equal(Y1, Yb)
    X = np.concatenate([X1, X2])
    assert X.shape == (2000, 24) and Y2.shape == (1300, 10)
    assert np.all(np.abs(np.concatenate([Y1, Y2])) <= 1.0)
    # runs of 20-80 ticks in one region, carried across chunks: few jumps
    jumps = np.linalg.norm(np.diff(X, axis=0), axis=1) > 1.5
    assert 2000 / 80 - 5 < jumps.sum() < 2000 / 20
    nearest = np.argmin(((X[:, None, :] - a.centres[None]) ** 2).sum(-1), axis=1)
    assert len(np.unique(nearest)) == 7


def test_main_prints_one_json_summary_last(capsys: pytest.CaptureFixture[str]) -> None:
    assert growth.main(["--max-points", "1200", "--window", "50", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["max_points"] == 1200 and set(out["learners"]) == {"sogp", "roger"}
    for r in out["learners"].values():
        assert [s["points"] for s in r["steps"]] == [1000, 1200]
        assert r["rss_baseline_mb"] > 0
        for s in r["steps"]:
            assert 0 < s["median_ms"] <= s["p99_ms"] and s["mem_mb"] > 0
            assert s["rss_mb"] > 0
    assert out["learners"]["sogp"]["steps"][-1]["experts"] == 1
    assert isinstance(out["flat"], bool)
