"""The shootout core: two robots, scorer vs goalie, from the field-test locations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.sim import field as fld
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.field_test import GOALIE_X, load_locations, trial_seed
from backend.sim.task import shot_start
from research import shootout
from research.shootout import Player, pool_shootouts, run_shootout, shootout_start
from research.train_batch import train_batch

pytestmark = pytest.mark.slow  # research runs of several seconds each: not in test-fast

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
    g = shot_start(load_locations()[0])
    st = shootout_start(load_locations()[0])
    assert (st.other_x, st.other_y, st.other_heading) == (g.robot_x, g.robot_y, g.robot_heading)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown locations"):
        run_shootout([Player.hcc("ugs")], [Player.hcc("goalie")], locations=[14])
    with pytest.raises(ValueError, match="at least one"):
        run_shootout([], [Player.hcc("goalie")])
    with pytest.raises(ValueError, match="unknown controller"):
        Player.hcc("striker")


@pytest.fixture(scope="module")
def saved_models(tmp_path_factory) -> tuple[str, str]:
    """A small learned scorer and goalie, saved (so the command does not train)."""
    d = tmp_path_factory.mktemp("models")
    train_batch("ugs", "sogp", 0, locations=[13], max_ticks=200).learner.save(d / "s.npz")
    train_batch("goalie", "sogp", 0, locations=[2], max_ticks=200).learner.save(d / "g.npz")
    return str(d / "s.npz"), str(d / "g.npz")


def test_command_with_saved_models(saved_models, capsys) -> None:
    scorer, goalie = saved_models
    argv = ["--scorer-model", scorer, "--goalie-model", goalie, "--locations", "13"]
    rc = shootout.main([*argv, "--max-ticks", "150", "--json"])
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
    # One seed keeps the single-run shape and adds the pooled view of that one run.
    assert out["seed"] == 0 and out["seeds"] == [0]
    assert all(len(p["trials"]) == 1 for p in out["pairings"])
    assert [p["goals"] for p in out["pooled"]] == [p["goals"] for p in out["pairings"]]
    assert all(p["rate_sd"] == 0.0 for p in out["pooled"])
    with pytest.raises(SystemExit):
        shootout.main(["--scorer-model", scorer + ".missing", "--goalie-model", goalie])


def test_pooling_over_seeds() -> None:
    """Pooled goals are the per-seed goals summed, per pairing and per location; the rate's
    mean and sd are over the seeds' own rates."""
    players = ([Player.hcc("ugs")], [Player.hcc("goalie"), Player("still", False, _Still)])
    runs = [run_shootout(*players, 2, s, locations=[5, 13], max_ticks=600) for s in (0, 1)]
    pooled = pool_shootouts(runs)
    assert pooled.seeds == [0, 1] and pooled.seconds == pytest.approx(sum(r.seconds for r in runs))
    for p in pooled.pairings:
        per_seed = [r.pairing(p.scorer, p.goalie) for r in runs]
        assert p.goals_per_seed == [r.goals for r in per_seed]
        assert p.goals == sum(r.goals for r in per_seed) and p.attempts == 8
        for i in (5, 13):
            assert p.per_location[i] == sum(r.per_location().get(i, 0) for r in per_seed)
            assert p.attempts_per_location[i] == 4
        rates = [r.goals / r.attempts for r in per_seed]
        assert p.rate_mean == pytest.approx(np.mean(rates))
        assert p.rate_sd == pytest.approx(np.std(rates, ddof=1))
        blocked = [t for r in per_seed for t in r.trials if t.goalie_blocks > 0]
        assert p.goals_after_block == sum(t.goal for t in blocked)
        assert p.saves_with_block == sum(not t.goal for t in blocked)
    # Against the standing goalie the scorer scores, so the sums are not of zeros.
    assert pooled.pairing("hcc ugs", "still").goals > 0
    table = pooled.table().splitlines()
    assert table[0] == "pooled over seeds [0, 1], per location of 4"
    assert f"{pooled.pairing('hcc ugs', 'still').goals}/8" in table[-1]
    with pytest.raises(ValueError, match="repeated seeds"):
        pool_shootouts([runs[0], runs[0]])
    with pytest.raises(ValueError, match="differs"):
        pool_shootouts([runs[0], run_shootout(*players, 1, 2, locations=[5, 13], max_ticks=600)])
    with pytest.raises(ValueError, match="at least one"):
        pool_shootouts([])


def test_command_over_seeds(saved_models, capsys) -> None:
    scorer, goalie = saved_models
    argv = ["--scorer-model", scorer, "--goalie-model", goalie, "--locations", "5,13"]
    assert shootout.main([*argv, "--max-ticks", "600", "--seeds", "0", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["seeds"] == [0, 1] and [r["seed"] for r in out["runs"]] == [0, 1]
    assert out["locations"] == [5, 13] and out["trials_per_location"] == 1
    assert all(r["scorer_policy"] == {"model": scorer} for r in out["runs"])
    assert len(out["pooled"]) == 4
    for j, p in enumerate(out["pooled"]):
        runs = [r["pairings"][j] for r in out["runs"]]
        assert all((r["scorer"], r["goalie"]) == (p["scorer"], p["goalie"]) for r in runs)
        assert p["goals"] == sum(r["goals"] for r in runs)
        assert p["attempts"] == sum(r["attempts"] for r in runs) == 4
        assert [s["goals"] for s in p["per_seed"]] == [r["goals"] for r in runs]
        assert p["per_location"] == {
            k: sum(r["per_location"][k] for r in runs) for k in ("5", "13")
        }
        assert p["rate"] == pytest.approx(p["goals"] / p["attempts"], abs=1e-4)
        rates = [p["rate"], p["rate_mean"], p["rate_sd"], *p["per_location_rate"].values()]
        assert all(0.0 <= r <= 1.0 for r in rates)
    assert sum(p["goals"] for p in out["pooled"]) > 0  # the HCCs score here
    with pytest.raises(SystemExit):
        shootout.main([*argv, "--seed", "0", "--seeds", "1"])
    with pytest.raises(SystemExit):
        shootout.main([*argv, "--seeds", "1", "1"])


def test_meta_expert_scorer() -> None:
    """The thesis' shootout scorer: ROGER meta-experts under the MGS transitioner, trained
    here from one location, score from there past a goalie that stands still."""
    player, info = shootout.meta_expert_scorer("mgs", 0, locations=[10])
    assert player.learned and player.name == "learned mgs"
    assert info["scorer"] == "roger_meta" and info["trained"]["learner"] == "roger"
    assert len(info["meta_experts"]["experts_per_subtask"]) == 4  # seek, trap, aim, kick
    a, b = player.make(), player.make()
    assert a.hcc is not b.hcc  # every trial gets its own transitioner state
    still = Player("still", False, lambda: _Still())
    res = run_shootout([player], [still], 2, 0, locations=[10], max_ticks=900)
    assert res.pairing("learned mgs", "still").goals >= 1
    with pytest.raises(ValueError, match="multi-state"):
        shootout.meta_expert_scorer("ugs", 0, locations=[10])


def test_command_meta_scorer_bad_input(saved_models) -> None:
    scorer, goalie = saved_models
    meta = ["--scorer-learner", "roger_meta", "--goalie-model", goalie]
    with pytest.raises(SystemExit):  # the meta-expert scorer is trained, not loaded
        shootout.main(["--scorer", "mgs", *meta, "--scorer-model", scorer])
    with pytest.raises(SystemExit):  # the unimap HCC has no subtasks to group experts by
        shootout.main(["--scorer", "ugs", *meta])
