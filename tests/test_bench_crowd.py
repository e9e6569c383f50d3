"""``bench.crowd`` and ``bench.study_export`` on small runs: the JSON keys the issue names,
a study played through the real server with its trainer deciding versions, and the
export's figures from a fresh process."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import crowd, study_export


def test_the_export_bench_reports_rows_and_memory(tmp_path: Path, capsys: pytest.CaptureFixture):
    assert study_export.main(["--rows", "3000", "--participants", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["rows"] == 3000 and out["export_rows_per_s"] > 0 and out["export_rss_mb"] >= 0
    assert set(out) >= {"rows", "seconds", "export_rows_per_s", "export_rss_mb", "bytes"}


@pytest.mark.server
def test_a_short_crowd_study_through_the_real_server(tmp_path: Path, capsys: pytest.CaptureFixture):
    argv = ["--tasks", "ugs", "--trials", "1", "--trial-seconds", "8", "--min-new-pairs", "300",
            "--export-rows", "2000", "--db-dir", str(tmp_path), "--plot",
            str(tmp_path / "curve.png"), "--json"]  # fmt: skip
    assert crowd.main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"ugs_over_hcc", "goalie_over_hcc", "versions", "worse_promoted",
            "export_rows_per_s", "export_rss_mb"} <= set(out)  # fmt: skip
    ugs = out["tasks"]["ugs"]
    assert ugs["completed"] == 6 and ugs["errors"] == 0 and ugs["scope"].startswith("study/")
    assert out["versions"] == ugs["versions"] >= 1 and out["goalie_over_hcc"] is None
    assert ugs["current"] is not None and out["ugs_over_hcc"] == ugs["over_hcc"]
    assert out["worse_promoted"] == ugs["worse_promoted"] and out["export"]["rows"] == 2000
    assert (tmp_path / "curve.png").stat().st_size > 1000
