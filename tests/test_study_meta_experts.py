"""The §5.3.2 meta-expert protocol and the commanded-tick filter of the batch protocol."""

from __future__ import annotations

import numpy as np
import pytest

from backend.learners.roger import ROGER
from backend.learners.sogp import SOGP, SOGPConfig
from backend.sim.aibo import BLOCK_TICKS, KICK_TICKS
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION, KICK_INDEX
from backend.sim.controllers import make_controller
from backend.sim.field_test import FieldTestResult, LocationResult
from research.evaluate_policy import RowResult, evaluate_task, table
from research.meta_experts import (
    MetaExpertPolicy,
    MetaExperts,
    build_meta_experts,
    expert_labels,
    meta_expert_config,
)
from research.train_batch import Demonstrations, commanded_ticks, training_indices


def test_commanded_ticks_drop_what_a_motion_ignores() -> None:
    a = np.zeros((80, 10))
    a[2, KICK_INDEX] = 1.0  # the robot kicks: the next KICK_TICKS − 1 commands are ignored
    a[30, KICK_INDEX] = -1.0  # a block
    a[33, KICK_INDEX] = 1.0  # a kick inside the block motion: ignored, starts nothing
    ok = commanded_ticks(a)
    assert ok[2] and not ok[3 : 2 + KICK_TICKS].any() and ok[2 + KICK_TICKS]
    assert ok[30] and not ok[31 : 30 + BLOCK_TICKS].any() and ok[30 + BLOCK_TICKS]
    assert ok.sum() == 80 - (KICK_TICKS - 1) - (BLOCK_TICKS - 1)
    # A new trial ends the motion: its first ticks are commanded.
    episodes = np.where(np.arange(80) < 8, 0, 1)
    ok = commanded_ticks(a, episodes)
    assert not ok[3:8].any() and ok[8:20].all()
    # Holding the motion's own command (mgs_hold) is consistent with it: kept, and the
    # hold does not start a second motion (tick 2 + KICK_TICKS is a fresh command).
    a[3 : 2 + KICK_TICKS, KICK_INDEX] = 1.0
    a[31 : 30 + BLOCK_TICKS, KICK_INDEX] = -1.0
    ok = commanded_ticks(a)
    assert ok[: 2 + KICK_TICKS].all() and ok[30 : 30 + BLOCK_TICKS].all()
    a[2 + KICK_TICKS, KICK_INDEX] = 1.0  # a kick once the motion has played starts one
    assert not commanded_ticks(a)[3 + KICK_TICKS]


def test_training_indices_drop_motion_ticks_on_mgs_only() -> None:
    a = np.zeros((40, 10))
    a[0, KICK_INDEX] = 1.0
    states = np.full(40, 3)
    mgs = Demonstrations("mgs", np.zeros((40, 24)), a, states, 0, 0.0)
    ugs = Demonstrations("ugs", np.zeros((40, 24)), a, states, 0, 0.0)
    assert list(training_indices(mgs, "roger")) == [0, *range(KICK_TICKS, 40)]
    assert list(training_indices(ugs, "roger")) == list(range(40))


def _two_subtasks(n: int = 120) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two clusters in input and output, each the data of one 'subtask' (0 and 1)."""
    rng = np.random.default_rng(0)
    s = np.repeat([0, 1], n // 2)
    X = np.where(s[:, None] == 0, -0.6, 0.6) + 0.05 * rng.normal(size=(n, 2))
    Y = np.where(s[:, None] == 0, -0.8, 0.8) + 0.02 * rng.normal(size=(n, 1))
    return X, Y, s


def test_meta_experts_group_experts_by_plurality_subtask() -> None:
    X, Y, s = _two_subtasks()
    cfg = ROGER.Config(w=0.5, lambda0=0.01, window=len(X))
    model = ROGER(2, 1, cfg, seed=0)
    model.update_many(X, Y)
    labels = expert_labels(model, len(X))
    assert len(np.unique(labels)) >= 2
    meta = build_meta_experts(model, X, Y, s, 2)
    assert set(meta.assignment.values()) == {0, 1}
    assert meta.borrowed == [] and sum(meta.points) == len(X)
    for j, x in ((0, np.array([-0.6, -0.6])), (1, np.array([0.6, 0.6]))):
        mean, _ = meta.models[j].predict_mean_var(x)
        assert mean[0] == pytest.approx(-0.8 if j == 0 else 0.8, abs=0.1)


def test_meta_experts_take_the_study_settings_not_the_experts_width() -> None:
    # The MGS ROGER's experts are wide (they must not fit two subtasks at once); its
    # meta-experts keep SOGP's width and ROGER's noise and capacity.
    X, Y, s = _two_subtasks()
    model = ROGER(2, 1, ROGER.Config(w=0.8, noise=0.02, lambda0=0.01, window=len(X)), seed=0)
    model.update_many(X, Y)
    cfg = meta_expert_config(model, "mgs")
    assert (cfg.w, cfg.noise, cfg.capacity) == (0.2, 0.02, model.gp_config_.capacity)
    assert meta_expert_config(model, "ugs") == model.gp_config_  # no overrides there
    meta = build_meta_experts(model, X, Y, s, 2, config=cfg)
    plain = build_meta_experts(model, X, Y, s, 2)
    assert all(gp.config == cfg for gp in meta.models)
    assert all(gp.config == model.gp_config_ for gp in plain.models)
    assert meta.points == plain.points  # the same grouping, other SOGPs


def test_meta_experts_need_every_training_label() -> None:
    X, Y, s = _two_subtasks()
    model = ROGER(2, 1, ROGER.Config(w=0.5, window=50), seed=0)
    model.update_many(X, Y)
    with pytest.raises(ValueError, match="window"):
        build_meta_experts(model, X, Y, s, 2)


def test_subtask_without_an_expert_borrows_its_largest_holder() -> None:
    X, Y, s = _two_subtasks()
    model = ROGER(2, 1, ROGER.Config(w=0.5, window=len(X)), seed=0)
    model.update_many(X, Y)
    s3 = s.copy()
    s3[:5] = 2  # a third subtask that is a minority in whichever expert holds it
    meta = build_meta_experts(model, X, Y, s3, 3)
    assert meta.borrowed == [2]
    assert meta.points[2] > 5


def test_shared_experts_serve_every_subtask_with_a_fair_share() -> None:
    """A third subtask that is a minority of the expert holding it: plurality gives its
    points to no meta-expert of its own (it borrows the whole holder); with shared experts
    the holder serves both subtasks, and a share above the minority's removes that again."""
    X, Y, s = _two_subtasks()
    model = ROGER(2, 1, ROGER.Config(w=0.5, window=len(X)), seed=0)
    model.update_many(X, Y)
    labels = expert_labels(model, len(X))
    holder = labels[0]
    rows = np.flatnonzero(labels == holder)
    s3 = s.copy()
    s3[rows[: max(2, len(rows) // 4)]] = 2  # about a quarter of the holder's points
    share = np.mean(s3[rows] == 2)
    assert 0.15 < share < 0.5
    plural = build_meta_experts(model, X, Y, s3, 3)
    shared = build_meta_experts(model, X, Y, s3, 3, min_share=0.1)
    assert plural.borrowed == [2] and shared.borrowed == []
    assert shared.serves[int(holder)] == {int(np.argmax(np.bincount(s3[rows]))), 2}
    assert shared.points[2] == len(rows)  # the whole holder, not only the minority's points
    # Every other meta-expert keeps its plurality experts: never fewer points than before.
    assert all(a >= b for a, b in zip(shared.points[:2], plural.points[:2], strict=True))
    assert shared.summary()["shared_experts_per_subtask"][2] == 1
    strict = build_meta_experts(model, X, Y, s3, 3, min_share=0.9)
    assert strict.borrowed == [2] and strict.points == plural.points
    with pytest.raises(ValueError, match="min_share"):
        build_meta_experts(model, X, Y, s3, 3, min_share=0.0)


def test_meta_policy_acts_with_the_expert_of_the_hcc_state() -> None:
    """Each meta-expert here outputs a constant turn; the policy's turn must be the one of
    the state the MGS HCC is in after deciding (seek on an empty field)."""
    models = []
    for j in range(4):
        gp = SOGP(24, 10, SOGPConfig(w=1.0, noise=0.01), seed=None)
        y = np.zeros(10)
        y[2] = 0.2 * (j + 1)
        for x in np.random.default_rng(j).uniform(-1, 1, (30, 24)):
            gp._update(x, y)
        models.append(gp)
    pol = MetaExpertPolicy(MetaExperts(models, {}, [30] * 4), lambda: make_controller("mgs"))
    pol.reset()
    p = AIBO_PERCEPTION.from_unit(np.zeros(24))
    a = pol.act(p)
    assert pol.hcc.state == "seek"
    turn = AIBO_ACTUATION.to_unit(a)[2]
    assert turn == pytest.approx(0.2, abs=0.05)
    with pytest.raises(ValueError):
        MetaExpertPolicy(MetaExperts(models[:3], {}, [30] * 3), lambda: make_controller("mgs"))


def test_meta_row_only_on_the_multimap_scorer() -> None:
    for row in ("roger_meta", "roger_meta_shared"):
        with pytest.raises(ValueError, match=row):
            evaluate_task("ugs", [row], [0], trials=1, locations=[5], max_ticks=10)


def test_table_keeps_its_columns_aligned_for_long_row_names() -> None:
    def run(name: str, wins: list[int]) -> FieldTestResult:
        per = [LocationResult(i + 1, f"loc {i + 1}", w, 3) for i, w in enumerate(wins)]
        return FieldTestResult(name, "score", 0, 3, per, [])

    rows = {
        "hcc": RowResult("hcc", [run("hcc", [3, 3])]),
        "roger_meta_shared": RowResult("roger_meta_shared", [run("x", [1, 0])]),
    }
    lines = table("mgs", rows).splitlines()
    assert lines[2].startswith("HCC ") and lines[3].startswith("ROGER_META_SHARED ")
    # Every row's per-location cells end in the same columns as the header's.
    assert len({len(line) for line in lines[1:]}) == 1
    assert lines[3].split()[1:3] == ["1/3", "0/3"]


def test_the_ceiling_row_runs_on_its_own() -> None:
    # Asked for alone, the subtask-pure ceiling still records its demonstrations and runs
    # (it needs no learner row beside it).
    res = evaluate_task("mgs", ["subtask_meta"], [0], trials=1, locations=[5], max_ticks=60)
    row = res["subtask_meta"]
    assert len(row.runs) == 1 and row.runs[0].attempts == 1
    assert sum(row.facts[0]["meta_points"]) > 0
    assert np.isfinite(row.mse[0])
