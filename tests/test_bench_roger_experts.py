"""bench.roger_experts: the stream has the advertised structure and the JSON summary is honest."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench import roger_experts


def test_stream_dwells_in_regions_and_stays_in_range() -> None:
    X, Y = roger_experts.stream(2000, clusters=7, seed=3)
    assert X.shape == (2000, 24) and Y.shape == (2000, 10)
    assert np.all(np.abs(Y) <= 1.0)
    X2, Y2 = roger_experts.stream(2000, clusters=7, seed=3)
    np.testing.assert_array_equal(X, X2)
    np.testing.assert_array_equal(Y, Y2)
    # consecutive inputs are mostly from the same region (runs of 20-80 ticks)
    jumps = np.linalg.norm(np.diff(X, axis=0), axis=1)
    assert np.mean(jumps > 1.5) < 0.06


def test_main_prints_one_json_summary_last(capsys: pytest.CaptureFixture[str]) -> None:
    assert roger_experts.main(["--points", "300", "--clusters", "4", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["points"] == 300
    assert summary["experts"] >= 1
    assert summary["distinct_experts"] >= summary["experts"]
    assert summary["roger_mem_mb"] > 0 and summary["roger_p99_ms"] > 0
    assert summary["p99_over_sogp"] == pytest.approx(
        summary["roger_p99_ms"] / summary["sogp_p99_ms"]
    )
    # The RSS figures: the whole process, split into the baseline read before the learners
    # are built and what they added to the peak.
    assert summary["rss_imports_mb"] > 0 and 0 < summary["rss_baseline_mb"] <= summary["rss_mb"]
    assert summary["rss_growth_mb"] == pytest.approx(summary["rss_mb"] - summary["rss_baseline_mb"])


def test_the_temporal_learners_switch_gate_is_a_setting_of_its_kind(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = ["--points", "300", "--clusters", "4", "--json", "--kind", "roger_temporal"]
    assert roger_experts.main([*args, "--switch-gate", "softmax"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["kind"] == "roger_temporal" and summary["switch_gate"] == "softmax"
    assert summary["roger_p99_ms"] > 0
    with pytest.raises(SystemExit):
        roger_experts.main(["--points", "300", "--switch-gate", "softmax"])  # plain ROGER
    assert "--switch-gate" in capsys.readouterr().err
