"""bench.soccer's command line: the rows asked for, a table, and one JSON object last."""

from __future__ import annotations

import json

import pytest

from bench import soccer
from research.plots import load_results


def test_quick_mgs_hcc_row_prints_its_table_and_json_last(capsys, tmp_path) -> None:
    rows_out = tmp_path / "rows.json"
    args = ["--quick", "--task", "mgs", "--rows", "hcc", "--rows-out", str(rows_out), "--json"]
    assert soccer.main(args) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0] == "MULTIMAP GOAL SCORER"
    assert out[2].startswith("HCC ") and "1/1" in out[2]
    summary = json.loads(out[-1])
    assert summary["quick"] is True and summary["seeds"] == [0]
    mgs = summary["mgs"]
    assert set(mgs) == {"hcc", "std", "ratios", "target_ratio"}
    assert mgs["ratios"] == {}  # no learner rows, nothing to divide by the HCC
    assert 0.75 <= mgs["hcc"] <= 1.0 and mgs["target_ratio"] == 0.6
    assert "ugs" not in summary and "goalie" not in summary
    # the same run's rows in full, which the per-location plots read
    full = json.loads(rows_out.read_text())
    assert set(full) == {"mgs", "wall_seconds"}
    assert full["mgs"]["hcc"]["mean"] == mgs["hcc"]
    assert len(full["mgs"]["hcc"]["per_location"]) == len(soccer.QUICK_LOCATIONS)
    merged = load_results([rows_out])
    assert [r.row for r in merged["mgs"]] == ["hcc"]


def test_a_meta_expert_row_on_a_task_without_subtasks_is_a_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        soccer.main(["--quick", "--task", "ugs", "--rows", "roger_meta_shared"])
    assert exc.value.code == 2
    assert "roger_meta_shared" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        soccer.main(["--quick", "--rows", "no_such_row"])


def test_roger_experts_are_the_mean_over_seeds_with_each_seed_kept() -> None:
    # the full run's seeds 0-2 (docs/benchmarks.md): seed 0 alone was reported before
    assert soccer.experts_summary([50, 43, 46]) == {
        "mgs_roger_experts": 46,
        "mgs_roger_experts_per_seed": [50, 43, 46],
    }
    assert soccer.experts_summary([31])["mgs_roger_experts"] == 31
    with pytest.raises(ValueError):
        soccer.experts_summary([])
