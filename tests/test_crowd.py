"""The crowd protocol end to end (a real loopback server, bots over the public protocol, the
policy trained from the logged demonstrations), its training-set variants and its CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from backend.crowd.reliability import ReliabilityEstimate
from backend.sessions.snapshot import learner_from_bytes
from backend.storage.models import PlaySession, Policy, SampleRecord
from research.train_crowd import ROSTER, VARIANTS, main, roster, training_indices


@pytest.mark.slow
def test_a_short_crowd_run_trains_one_policy_from_everybody_and_finds_the_unreliable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    # careful (σ 0.02), confused (wrong on 30 % of 0.2 s segments), shaky (σ 0.15), all
    # from start location 5 so that their states overlap in a few seconds of play; short
    # segments, so that even a server slowed by a loaded machine sees several wrong ones
    code = main(
        ["--task", "ugs", "--bots", "3", "--seconds", "8", "--seeds", "0", "--no-evaluate",
         "--segment-frames", "6", "--starts", "5", "--db-dir", str(tmp_path), "--json"]
    )  # fmt: skip
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    run = out["runs"][0]
    demos = {d["name"]: d for d in run["demonstrators"]}
    assert set(demos) == {"careful", "confused", "shaky"}
    users = {str(d["user_id"]) for d in demos.values()}
    assert len(users) == 3  # one account each

    # every demonstrator's samples are in the log and in the pooled policy's training set
    db = tmp_path / "crowd_ugs_seed0.db"
    engine = create_engine(f"sqlite:///{db}")
    with Session(engine) as s:
        per_user = dict(
            s.execute(
                select(PlaySession.user_id, func.count(SampleRecord.id))
                .join(SampleRecord, SampleRecord.session_id == PlaySession.id)
                .group_by(PlaySession.user_id)
            ).all()
        )
        policies = {p.meta["variant"]: p for p in s.scalars(select(Policy))}
    engine.dispose()
    for d in demos.values():
        assert d["samples"] > 30  # ≈ 240 frames each at 30 Hz; one pair per applied answer
        assert d["samples"] <= per_user[d["user_id"]]
    pooled = run["variants"]["pooled"]
    assert set(pooled["by_demonstrator"]) == users
    assert sum(pooled["by_demonstrator"].values()) == run["samples"] == pooled["training_points"]

    # the truth the bots knew: only the confused one is often wrong
    assert demos["careful"]["true_mse"] < 1e-3 < demos["shaky"]["true_mse"] < 0.05
    assert demos["confused"]["true_mse"] > 0.05
    # the estimate from the data alone ranks the confused demonstrator last
    rel = {name: d["reliability"] for name, d in demos.items()}
    assert rel["confused"] == min(rel.values()) < 1.0
    assert rel["careful"] == 1.0

    # the variants: oracle only the reliable profile, weighted leans away from the confused
    assert set(run["variants"]["oracle"]["by_demonstrator"]) == {str(demos["careful"]["user_id"])}
    weighted = run["variants"]["weighted"]["by_demonstrator"]
    cid = str(demos["confused"]["user_id"])
    assert weighted.get(cid, 0) < pooled["by_demonstrator"][cid]
    # each variant is a saved policy of the run's database, a loadable learner
    assert set(policies) == set(VARIANTS)
    learner = learner_from_bytes(policies["pooled"].snapshot)
    assert (learner.kind, learner.in_dim, learner.out_dim) == ("sogp", 24, 10)
    assert learner.n_seen_ == pooled["training_points"]
    assert policies["weighted"].meta["by_demonstrator"] == weighted


def _estimate(reliability: list[float]) -> ReliabilityEstimate:
    r = np.array(reliability)
    return ReliabilityEstimate(np.array([1, 2, 3]), 0.01 / r, r, np.array([4, 4, 4]), 1)


def test_training_sets_of_the_variants():
    users = np.repeat([1, 2, 3], 4)
    est = _estimate([1.0, 0.25, 0.1])
    assert training_indices("pooled", users, est, [1], 100, 0.5).tolist() == list(range(12))
    # capped: evenly over demonstrators (backend.crowd.training_set), one point each
    assert training_indices("pooled", users, est, [1], 3, 0.5).tolist() == [0, 4, 8]
    assert set(users[training_indices("filtered", users, est, [1], 100, 0.2)]) == {1, 2}
    assert set(users[training_indices("oracle", users, est, [1, 3], 100, 0.5)]) == {1, 3}
    weighted = users[training_indices("weighted", users, est, [1], 100, 0.5)]
    assert np.sum(weighted == 1) == 4 and np.sum(weighted == 2) == 1
    with pytest.raises(ValueError, match="unknown variant"):
        training_indices("best", users, est, [1], 10, 0.5)


def test_the_roster_cycles_with_distinct_names():
    crowd = roster(8)
    assert [p.name for p in crowd[:6]] == [p.name for p in ROSTER]
    assert [p.name for p in crowd[6:]] == [f"{ROSTER[0].name}2", f"{ROSTER[1].name}2"]
    assert sum(not p.reliable for p in ROSTER) >= 2 and sum(p.reliable for p in ROSTER) >= 2
    with pytest.raises(ValueError):
        roster(1)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--bots", "1"], "--bots must be >= 2"),
        (["--threshold", "0"], "--threshold must be in"),
        (["--threshold", "1.5"], "--threshold must be in"),
        (["--seconds", "-3"], "positive"),
        (["--trials", "0"], "--trials must be >= 1"),
        (["--max-points", "0"], "--max-points must be >= 1"),
        (["--locations", "0,14"], "--locations must name"),
        (["--starts", "x"], "--locations takes"),
        (["--task", "chess"], "invalid choice"),
    ],
)
def test_usage_errors(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
