"""The 13-location field test, the evaluate CLI, and the thesis' Table 5.1 pattern."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from backend.sim import field as fld
from backend.sim import field_test as ft
from backend.sim.controllers import make_controller
from backend.sim.controllers.aliasing import aliasing
from backend.sim.evaluate import main as evaluate_main
from backend.sim.task import get_task


class StandStill:
    """A goalie that does nothing: the baseline a real goalie must beat."""

    name = "null"

    def act(self, perception: np.ndarray) -> np.ndarray:
        assert perception.shape == (24,)
        return np.array([0, 0, 0, -0.2, 0, 0, 0, 0.3, 0, 0], dtype=float)


def test_thirteen_locations_spread_over_the_field():
    locs = ft.load_locations()
    assert [loc.index for loc in locs] == list(range(1, 14))
    balls = np.array([(loc.start.ball_x, loc.start.ball_y) for loc in locs])
    robots = np.array([(loc.start.robot_x, loc.start.robot_y) for loc in locs])
    assert len({tuple(b) for b in balls}) == 13
    for (bx, by), (rx, ry) in zip(balls, robots, strict=True):
        assert fld.inside_field(bx, by, margin=0.2) and fld.inside_field(rx, ry, margin=0.15)
        assert 0.4 < math.hypot(bx - rx, by - ry) < 1.5  # robot starts near, not on, the ball
    # Both halves, both wings, and a range of distances to the goal.
    assert balls[:, 0].min() < -2 and balls[:, 0].max() > 2
    assert balls[:, 1].min() < -1.5 and balls[:, 1].max() > 1.5
    # The platform reads the same file (0-based index).
    assert fld.load_start_locations()[4] == locs[4].start


def test_goalie_start_puts_the_shooter_behind_the_ball_facing_the_goal():
    for loc in ft.load_locations():
        st = get_task("goalie").start(loc)
        assert st.other_role == "shooter" and st.robot_x > fld.GOAL_LINE_X - 0.5
        to_goal = math.atan2(-st.other_y, fld.GOAL_LINE_X - st.other_x)
        assert abs(math.remainder(st.other_heading - to_goal, 2 * math.pi)) < 0.05
        # The ball lies between shooter and goal.
        assert math.hypot(fld.GOAL_LINE_X - st.ball_x, st.ball_y) < math.hypot(
            fld.GOAL_LINE_X - st.other_x, st.other_y
        )


def test_trial_seeds_are_fixed_and_independent():
    assert ft.trial_seed(0, 3, 1) == ft.trial_seed(0, 3, 1)
    seeds = {ft.trial_seed(s, loc, k) for s in (0, 1) for loc in range(1, 14) for k in range(3)}
    assert len(seeds) == 2 * 13 * 3


def test_field_test_is_deterministic_and_reports_progress():
    calls = []

    def run(seed):
        return ft.run_field_test(
            lambda: make_controller("mgs"),
            "score",
            2,
            seed,
            locations=[5],
            max_ticks=400,
            progress=lambda d, t: calls.append((d, t)),
        )

    a, b, c = run(0), run(0), run(1)
    assert [t.ticks for t in a.trials] == [t.ticks for t in b.trials]
    assert a.to_dict() == b.to_dict()
    assert [t.seed for t in a.trials] != [t.seed for t in c.trials]
    assert calls[:2] == [(1, 2), (2, 2)]
    d = json.loads(json.dumps(a.to_dict()))
    assert d["per_location"][0]["location"] == 5 and d["per_location"][0]["trials"] == 2


def test_a_goal_ends_the_trial_early_with_success():
    res = ft.run_field_test(lambda: make_controller("ugs"), "score", 1, 0, locations=[5])
    (trial,) = res.trials
    assert trial.success and trial.outcome == "goal" and trial.ticks < 1000
    assert res.success_rate == 1.0 and "1/1" in res.table()


def test_a_timeout_is_a_failure():
    res = ft.run_field_test(
        lambda: make_controller("ugs"), "score", 1, 0, locations=[1], max_ticks=30
    )
    assert not res.trials[0].success and res.trials[0].outcome == "timeout"
    assert res.trials[0].ticks == 30 and res.success_rate == 0.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"task": "keeper"},
        {"locations": [0]},
        {"locations": [14]},
        {"locations": []},
        {"trials_per_location": 0},
    ],
)
def test_bad_field_test_arguments_are_rejected(kwargs):
    args = {"task": "score", "trials_per_location": 1, "locations": [5]} | kwargs
    with pytest.raises(ValueError):
        ft.run_field_test(lambda: make_controller("ugs"), max_ticks=5, **args)


def test_controllers_see_only_the_perception():
    """The trial hands policies the 24-D perception; controller code never reads the world."""
    seen = []

    class Spy(StandStill):
        def act(self, perception):
            seen.append(perception.copy())
            return super().act(perception)

    ft.run_field_test(Spy, "goalie", 1, 0, locations=[5], max_ticks=50)
    assert seen and all(p.shape == (24,) for p in seen)
    for src in Path(ft.__file__).with_name("controllers").glob("*.py"):
        text = src.read_text()
        for forbidden in ("true_state", "backend.sim.aibo import", "backend.sim.world", "pymunk"):
            assert forbidden not in text, f"{src.name} uses {forbidden}"


def test_evaluate_cli_prints_the_table_and_one_json_object_last(capsys):
    assert (
        evaluate_main(["--controller", "mgs", "--trials", "1", "--locations", "5,7", "--json"]) == 0
    )
    out, err = capsys.readouterr()
    lines = out.strip().splitlines()
    assert lines[0].startswith("LOCATION") and "MGS" in lines[1]
    d = json.loads(lines[-1])
    assert d["controller"] == "mgs" and 0.0 <= d["success_rate"] <= 1.0
    assert [r["location"] for r in d["per_location"]] == [5, 7]
    assert "2/2 trials" in err  # the progress bar went to stderr
    with pytest.raises(SystemExit):
        evaluate_main(["--controller", "mgs", "--locations", "1,x"])


def test_render_starts_draws_one_png_per_location(tmp_path):
    paths = ft.render_starts(tmp_path)
    assert [p.name for p in paths] == [f"start_{i:02d}.png" for i in range(1, 14)]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


# --- thesis Table 5.1 pattern (quick version; the full run is python -m backend.sim.evaluate)


@pytest.mark.slow
def test_hand_coded_controllers_reproduce_the_table_5_1_pattern():
    rate = {
        name: ft.run_field_test(lambda n=name: make_controller(n), "score", 1, 7).success_rate
        for name in ("ugs", "mgs")
    }
    goalie = ft.run_field_test(lambda: make_controller("goalie"), "goalie", 1, 7)
    null = ft.run_field_test(StandStill, "goalie", 1, 7)
    assert rate["mgs"] > rate["ugs"] >= 0.3  # trapping lets the multimap scorer aim
    assert goalie.success_rate >= 0.5
    assert goalie.success_rate >= null.success_rate + 0.2  # it saves shots, not just stands


@pytest.mark.slow
def test_multimap_scorer_data_is_perceptually_aliased_and_unimap_scorer_data_is_not():
    data = {
        name: ft.collect_demonstrations(
            lambda n=name: make_controller(n), locations=[2, 5, 7, 10], max_ticks=1500
        )
        for name in ("ugs", "mgs")
    }
    rep = {name: aliasing(X, Y, radius=0.05, action_gap=1.0) for name, (X, Y, _) in data.items()}
    assert rep["mgs"].aliased_pairs >= 10
    assert rep["mgs"].aliased_fraction > 5 * rep["ugs"].aliased_fraction
    # Many MGS conflicts straddle its top-level FSM state (seek vs trap, aim vs kick); most
    # others lie between the trap's keyframe phases, hidden state as well.
    X, Y, S = data["mgs"]
    assert aliasing(X, Y, states=S).cross_state >= 0.3 * rep["mgs"].aliased_pairs


def test_choose_locations_keeps_the_order_given_and_refuses_unknown_ones() -> None:
    from backend.sim.field_test import choose_locations, load_locations

    assert [loc.index for loc in choose_locations()] == [loc.index for loc in load_locations()]
    assert [loc.index for loc in choose_locations([7, 2])] == [7, 2]
    for bad in ([0], [14], []):
        with pytest.raises(ValueError, match="unknown locations"):
            choose_locations(bad)
