"""The training commands as a user runs them: arguments, the saved learner and the JSON
summary on the last line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from backend.learners import load_learner
from research import train_batch, train_hgc

pytestmark = pytest.mark.slow  # research runs of several seconds each: not in test-fast


def _last_json(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_train_batch_saves_evaluates_and_prints_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    path = tmp_path / "goalie.npz"
    argv = ["--task", "goalie", "--learner", "sogp", "--locations", "1", "--save", str(path)]
    assert train_batch.main([*argv, "--evaluate", "--trials", "1", "--json"]) == 0
    out = _last_json(capsys)
    assert out["protocol"] == "batch" and out["saved"] == str(path)
    assert out["training_points"] > 0 and len(out["per_location"]) == 1
    assert 0.0 <= out["success_rate"] <= 1.0
    assert load_learner(path).n_seen_ == out["training_points"]


def test_train_hgc_counts_demonstration_ticks(capsys: pytest.CaptureFixture[str]):
    argv = ["--task", "goalie", "--learner", "sogp", "--locations", "1", "--rounds", "1"]
    assert train_hgc.main([*argv, "--json"]) == 0
    out = _last_json(capsys)
    assert out["protocol"] == "hgc"
    assert 0 < out["demonstration_ticks"] <= out["ticks"]


def test_bad_locations_are_a_usage_error(capsys: pytest.CaptureFixture[str]):
    with pytest.raises(SystemExit) as exc:
        train_batch.main(["--task", "ugs", "--learner", "sogp", "--locations", "1,x"])
    assert exc.value.code == 2
    assert "--locations takes e.g. 1,2,5" in capsys.readouterr().err
