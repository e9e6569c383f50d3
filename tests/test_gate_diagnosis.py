"""research.gate_diagnosis: the three readings of the robot's subtask over a tick range."""

from __future__ import annotations

import json

import pytest

from research import gate_diagnosis
from research.train_batch import record_demonstrations


@pytest.fixture
def few_demonstrations(monkeypatch: pytest.MonkeyPatch) -> None:
    # Two demonstrated trials instead of thirteen: the same pipeline, trained in seconds.
    def two(task: str, seed: int):
        return record_demonstrations(task, seed, locations=[1, 5], max_ticks=900)

    monkeypatch.setattr(gate_diagnosis, "record_demonstrations", two)


def test_the_diagnosis_reads_rule_demonstrations_and_gates_over_the_range(
    few_demonstrations: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        gate_diagnosis.main(
            [
                "--seed",
                "0",
                "--location",
                "5",
                "--first",
                "0",
                "--last",
                "120",
                "--neighbours",
                "5",
                "--json",
            ]
        )
        == 0
    )
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["ticks"] == [0, 119]
    for shares in (res["neighbour_subtasks"], res["answered_by"]):
        assert sum(shares.values()) == pytest.approx(1.0, abs=2e-3)
    # Seek is where every MGS trial starts, so its experts and neighbours are there.
    assert "seek" in res["neighbour_subtasks"] and "seek" in res["gate_best_median"]
    assert set(res["neighbour_subtasks"]) <= {"seek", "trap", "aim", "kick"}
    assert 0.0 <= res["hcc_trap_condition_share"] <= res["ball_visible_share"] <= 1.0
    # the study's MGS setting scores the experts with the softmax, read beside the densities
    assert res["switch_gate"] == "softmax" and set(res["switch_best_median"]) == set(
        res["gate_best_median"]
    )


def test_the_switch_gate_can_be_overridden(
    few_demonstrations: None, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--seed", "0", "--location", "5", "--first", "0", "--last", "60", "--json"]
    assert gate_diagnosis.main([*args, "--switch-gate", "density"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["switch_gate"] == "density"
    # the density's Viterbi scores are its gate densities, tempered by switch_gate_power
    for name, g in res["gate_best_median"].items():
        assert res["switch_best_median"][name] == pytest.approx(0.3 * g, abs=0.06)


def test_the_range_is_checked(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        gate_diagnosis.main(["--first", "600", "--last", "600"])
    assert "--first" in capsys.readouterr().err


def test_only_the_multimap_scorer_has_the_rule(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        gate_diagnosis.main(["--task", "ugs"])
    assert "invalid choice" in capsys.readouterr().err
