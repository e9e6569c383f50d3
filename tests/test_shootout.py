"""The shootout core: two robots, scorer vs goalie, from the field-test locations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.sim import field as fld
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.field_test import GOALIE_X, goalie_start, load_locations, trial_seed
from backend.study import shootout
from backend.study.shootout import Player, run_shootout, shootout_start
from backend.study.train_batch import train_batch

LOCS = [1, 2, 5, 13]


def test_hcc_vs_hcc_scores_and_saves_deterministically() -> None:
    a = run_shootout([Player.hcc("ugs")], [Player.hcc("goalie")], 1, 0, locations=LOCS)
    b = run_shootout([Player.hcc("ugs")], [Player.hcc("goalie")], 1, 0, locations=LOCS)
    pa, pb = a.pairing("hcc ugs", "hcc goalie"), b.pairing("hcc ugs", "hcc goalie")
    assert [t.outcome for t in pa.trials] == [t.outcome for t in pb.trials]
    assert [t.ticks for t in pa.trials] == [t.ticks for t in pb.trials]
    # The scorer gets some past the goalie and the goalie stops some: both sides play.
    assert 0 < pa.goals < pa.attempts == len(LOCS)
    assert pa.saves == pa.attempts - pa.goals
    # The goalie acts on its own perception: it blocks during the trials.
    assert sum(t.goalie_blocks for t in pa.trials) > 0
    for t in pa.trials:
        assert t.seed == trial_seed(0, t.location, t.trial)
        assert (t.outcome == "goal") == t.goal
        assert t.goal or t.ticks == a.max_ticks
    assert sum(pa.per_location().values()) == pa.goals


def test_goalie_matters() -> None:
    """A goalie that stands still concedes at least what the HCC goalie does, and more in
    total: the saves are the goalie's doing, not the scorer's misses."""
    still = Player("still", False, lambda: _Still())
    res = run_shootout([Player.hcc("ugs")], [Player.hcc("goalie"), still], 1, 0, locations=LOCS)
    hcc, idle = res.pairing("hcc ugs", "hcc goalie"), res.pairing("hcc ugs", "still")
    assert idle.goals > hcc.goals


class _Still:
    def act(self, perception: np.ndarray) -> np.ndarray:
        return np.zeros(10)


def test_pairings_share_seeds_and_bookkeeping() -> None:
    goalie_learner = train_batch("goalie", "sogp", 0, locations=[2], max_ticks=300).learner
    scorers = [Player.hcc("ugs"), Player.hcc("mgs")]
    goalies = [Player.of_learner(goalie_learner, "learned goalie"), Player.hcc("goalie")]
    done: list[int] = []
    res = run_shootout(
        scorers,
        goalies,
        2,
        3,
        locations=[2, 13],
        max_ticks=300,
        progress=lambda d, n: done.append(d) or None,
    )
    assert [(r.scorer, r.goalie) for r in res.pairings] == [
        ("hcc ugs", "learned goalie"),
        ("hcc ugs", "hcc goalie"),
        ("hcc mgs", "learned goalie"),
        ("hcc mgs", "hcc goalie"),
    ]
    assert done == list(range(1, 4 * 2 * 2 + 1))
    seeds = {tuple((t.location, t.trial, t.seed) for t in r.trials) for r in res.pairings}
    assert len(seeds) == 1  # every pairing from the same starts and noise
    assert [r.goalie_learned for r in res.pairings] == [True, False, True, False]
    d = json.loads(json.dumps(res.to_dict()))
    assert [p["goals"] for p in d["pairings"]] == [r.goals for r in res.pairings]
    assert all(p["attempts"] == 4 for p in d["pairings"])
    assert "hcc mgs vs hcc goalie" in res.table()
    with pytest.raises(KeyError):
        res.pairing("hcc ugs", "nobody")


def test_goalie_perception_is_egocentric() -> None:
    """The second robot at the goalie's spot sees what our robot sees from there: swapping
    the two robots' poses swaps their perceptions (noise-free), so a goalie trained as our
    robot needs no mirroring to play as the second robot."""
    quiet = AiboConfig(placement_noise=0.0, heading_noise=0.0)
    for loc in load_locations()[:4]:
        st = shootout_start(loc)
        swapped = fld.Start(
            robot_x=GOALIE_X,
            robot_y=0.0,
            robot_heading=math.pi,
            ball_x=st.ball_x,
            ball_y=st.ball_y,
            other_x=st.robot_x,
            other_y=st.robot_y,
            other_heading=st.robot_heading,
            other_role="shooter",
        )
        a, b = AiboSoccer(quiet), AiboSoccer(quiet)
        pa = a.reset(seed=0, start=st)
        pb = b.reset(seed=0, start=swapped)
        np.testing.assert_allclose(a.other_perception(), pb, atol=1e-9)
        np.testing.assert_allclose(b.other_perception(), pa, atol=1e-9)
    # The goalie stands where the goalie field test puts it.
    g = goalie_start(load_locations()[0])
    st = shootout_start(load_locations()[0])
    assert (st.other_x, st.other_y, st.other_heading) == (g.robot_x, g.robot_y, g.robot_heading)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown locations"):
        run_shootout([Player.hcc("ugs")], [Player.hcc("goalie")], locations=[14])
    with pytest.raises(ValueError, match="at least one"):
        run_shootout([], [Player.hcc("goalie")])
    with pytest.raises(ValueError, match="unknown controller"):
        Player.hcc("striker")


def test_command_with_saved_models(tmp_path, capsys) -> None:
    scorer = train_batch("ugs", "sogp", 0, locations=[13], max_ticks=200).learner
    goalie = train_batch("goalie", "sogp", 0, locations=[2], max_ticks=200).learner
    scorer.save(tmp_path / "s.npz")
    goalie.save(tmp_path / "g.npz")
    rc = shootout.main(
        [
            "--scorer-model",
            str(tmp_path / "s.npz"),
            "--goalie-model",
            str(tmp_path / "g.npz"),
            "--locations",
            "13",
            "--max-ticks",
            "150",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    names = [(p["scorer"], p["goalie"]) for p in out["pairings"]]
    assert names == [
        ("learned ugs", "learned goalie"),
        ("learned ugs", "hcc goalie"),
        ("hcc ugs", "learned goalie"),
        ("hcc ugs", "hcc goalie"),
    ]
    assert all(p["attempts"] == 1 for p in out["pairings"])
    with pytest.raises(SystemExit):
        shootout.main(["--scorer-model", str(tmp_path / "missing.npz"), "--goalie-model", "x"])
