"""The crowd trainer on synthetic crowd logs: the streaming pool against the whole-session
reader, the memory bound, the training set of each mode, the rebuild triggers, the gate
refusing a burst of bad demonstrations, and resuming after the trainer was killed."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from crowd_log import (
    D_IN,
    D_OUT,
    add_session,
    add_user,
    pairs_of,
    perceptions_unit,
    true_policy,
)
from service_client import migrate
from sqlalchemy import Engine, create_engine, func, select
from sqlalchemy.orm import Session

from backend.crowd import versions
from backend.crowd.evaluation import FieldTestPlan, Outcome
from backend.crowd.learning import task_learner
from backend.crowd.log import iter_log_rows
from backend.crowd.pool import PairPool
from backend.crowd.scope import TaskScope
from backend.crowd.trainer import CrowdTrainer, TrainerConfig
from backend.crowd.training_set import Mode
from backend.learners.base import Learner
from backend.sim.aibo_spaces import AIBO_ACTUATION
from backend.storage.demonstrations import load_demonstrations
from backend.storage.models import CrowdVersion, Evaluation, Policy

SHAKY = 0.06  # action noise σ of the shaky demonstrator ([-1, 1] units)
SCOPE = TaskScope("aibo", "ugs", task_learner("ugs", "sogp", {"capacity": 150}, 600))
TEST_X = perceptions_unit(np.random.default_rng(99), 260)


@pytest.fixture
def engine(tmp_path: Path) -> Engine:
    e = create_engine(migrate(f"sqlite:///{tmp_path / 'crowd.db'}"))
    yield e
    e.dispose()


def _quality(learner: Learner, plan: FieldTestPlan, progress: Callable[[int, int], None]):
    """A stand-in for the field test: 13 'trials', each a success when the policy's error
    on its 20 test perceptions is small (deterministic, better policies score more)."""
    Y, _ = learner.predict_many(TEST_X)
    err = np.mean((np.asarray(Y) - true_policy(TEST_X)) ** 2, axis=1).reshape(13, 20).mean(1)
    progress(13, 13)
    return Outcome(int(np.sum(err < 0.05)), 13, {"errors": err.round(4).tolist()})


def _hcc(plan: FieldTestPlan) -> Outcome:
    return Outcome(12, 13, {})


class Clock:
    def __init__(self, t: float = 2.0e9) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _trainer(engine: Engine, clock: Clock | None = None, evaluator=_quality, **cfg) -> CrowdTrainer:
    base = {"min_new_pairs": 200, "min_pairs": 20, "rebuild_seconds": 600.0}
    return CrowdTrainer(
        engine,
        [SCOPE],
        TrainerConfig(**{**base, **cfg}),
        clock=clock or Clock(),
        evaluator=evaluator,
        hcc_evaluator=_hcc,
        holder=None,
    )


def _versions(engine: Engine) -> list[CrowdVersion]:
    with Session(engine) as db:
        return versions.list_versions(db, SCOPE.key)


# -- the pool ---------------------------------------------------------------------------------
def test_the_streamed_pool_holds_exactly_the_re_aligned_pairs(engine: Engine):
    users = [add_user(engine) for _ in range(3)]
    for i, u in enumerate(users):
        add_session(engine, u, 90 + 10 * i, seed=i, lag=i + 1)
    add_session(engine, users[0], 50, seed=7, wall0=1.0e9 + 5)  # a second session
    add_session(engine, users[1], 40, seed=8, task="goalie")  # another scope
    whole = load_demonstrations(engine, platform="aibo", task="ugs")
    assert whole is not None
    pool = PairPool(D_IN, D_OUT, budget=10_000, max_per_demonstrator=4000)
    for rows in iter_log_rows(engine, SCOPE.sessions(), d_in=D_IN, d_out=D_OUT, chunk=37):
        pool.feed(rows)
    held = pool.pairs()
    made = [(90, 1), (100, 2), (110, 3), (50, 2)]  # (ticks, lag) of the ugs sessions
    assert len(held) == len(whole) == sum(pairs_of(n, lag) for n, lag in made)
    key = np.lexsort((held.frames, held.sessions))
    ref = np.lexsort((whole.frames, whole.sessions))
    assert np.array_equal(held.sessions[key], whole.sessions[ref])
    assert np.array_equal(held.frames[key], whole.frames[ref])
    assert np.array_equal(held.users[key], whole.users[ref])
    assert np.allclose(held.perceptions[key], whole.perceptions[ref])
    assert np.allclose(held.actions[key], whole.actions[ref])
    assert np.all(np.diff(held.wall) >= 0)  # logged order
    assert pool.counts() == whole.counts()

    # reading in two parts (rows stored after the first read) gives the same pool
    again = PairPool(D_IN, D_OUT, budget=10_000)
    first = next(iter_log_rows(engine, SCOPE.sessions(), d_in=D_IN, d_out=D_OUT, chunk=120))
    again.feed(first)
    for rows in iter_log_rows(
        engine, SCOPE.sessions(), after_id=again.read_through, d_in=D_IN, d_out=D_OUT
    ):
        again.feed(rows)
    assert again.counts() == pool.counts() and len(again.pairs()) == len(held)


def test_the_pool_memory_is_bounded_however_many_pairs_arrive(engine: Engine):
    users = [add_user(engine) for _ in range(6)]
    for i, u in enumerate(users):
        add_session(engine, u, 1500, seed=i)
    pool = PairPool(D_IN, D_OUT, budget=1200, max_per_demonstrator=400, min_per_demonstrator=64)
    for rows in iter_log_rows(engine, SCOPE.sessions(), d_in=D_IN, d_out=D_OUT, chunk=500):
        pool.feed(rows)
        assert pool.held() <= 1200
    assert pool.counts() == dict.fromkeys(users, pairs_of(1500))  # every pair counted
    held = pool.pairs()
    for u in users:  # each demonstrator's share spread over all their play
        frames = np.sort(held.frames[held.users == u])
        assert 100 <= len(frames) <= 200
        assert frames[0] < 20 and frames[-1] > 1300


# -- modes, triggers, the gate, resuming ------------------------------------------------------
def _crowd(engine: Engine, good: int = 3, bad: int = 1, ticks: int = 400) -> tuple[list, list]:
    g = [add_user(engine) for _ in range(good)]
    b = [add_user(engine) for _ in range(bad)]
    for i, u in enumerate(g):
        add_session(engine, u, ticks, seed=10 + i)
    for i, u in enumerate(b):
        add_session(engine, u, ticks, seed=50 + i, random_actions=True)
    return g, b


@pytest.mark.parametrize("mode", list(Mode))
def test_weighting_and_filtering_change_the_training_set_as_documented(engine: Engine, mode):
    good, (bad,) = _crowd(engine)
    shaky = add_user(engine)
    add_session(engine, shaky, 400, seed=60, noise=SHAKY)
    (report,) = _trainer(engine, mode=mode, threshold=0.5).step()
    assert report.built == 1
    (v,) = _versions(engine)
    rows = {d["user_id"]: d for d in v.demonstrators}
    assert v.applied_mode == mode.value and v.participants == 5
    assert {rows[u]["held"] for u in rows} == {pairs_of(400)}
    for u in good:  # the better half of the crowd: 1 (a good one above the median: ≈ 1)
        assert rows[u]["reliability"] > 0.95
    r = {u: rows[u]["reliability"] for u in rows}
    assert r[bad] < 0.01 < r[shaky] < 0.5  # random answers are far off the consensus
    if mode is Mode.POOLED:  # everybody alike: evenly over the five (the cap binds)
        assert {rows[u]["weight"] for u in rows} == {1.0}
        assert {rows[u]["used"] for u in rows} == {120}
    elif mode is Mode.WEIGHTED:  # the cap binds: the same points per unit of weight
        level = rows[good[0]]["used"] / r[good[0]]
        for u in rows:
            assert rows[u]["weight"] == pytest.approx(r[u], abs=1e-4)
            assert rows[u]["used"] == pytest.approx(level * r[u], abs=1.5)
        assert rows[bad]["used"] < rows[shaky]["used"] < min(rows[u]["used"] for u in good)
    else:  # filtered: both below the threshold left out, the cap shared by the rest
        assert rows[bad]["used"] == rows[shaky]["used"] == 0
        assert {rows[u]["used"] for u in good} == {200}
        assert {rows[u]["weight"] for u in good} == {1.0}
    assert v.training_points == sum(d["used"] for d in v.demonstrators) <= 600
    with Session(engine) as db:
        p = db.get(Policy, v.policy_id)
        assert p is not None and p.points_seen == v.training_points
        assert p.meta["crowd"] == {"scope": "aibo/ugs", "version": 1}


def test_rebuild_triggers_on_new_pairs_or_time(engine: Engine):
    clock = Clock()
    trainer = _trainer(engine, clock, min_new_pairs=500, rebuild_seconds=600.0)
    u = [add_user(engine) for _ in range(2)]
    add_session(engine, u[0], 300, seed=1, wall0=clock.t)  # 200 pairs: below M
    (r,) = trainer.step()
    assert r.built is None and r.new_pairs == pairs_of(300)
    clock.t += 601  # T passed since the first pair
    (r,) = trainer.step()
    assert r.built == 1 and r.decided == [(1, "promoted")]
    (r,) = trainer.step()
    assert r.built is None and r.new_pairs == 0  # nothing new
    add_session(engine, u[1], 800, seed=2, wall0=clock.t)  # 533 new pairs >= M
    (r,) = trainer.step()
    assert r.built == 2
    v1, v2 = _versions(engine)
    assert v2.parent_id == v1.id and v2.after_sample_id == v1.through_sample_id
    assert v2.pairs_new == pairs_of(800) and v2.pairs_total == pairs_of(300) + pairs_of(800)
    with Session(engine) as db:
        assert db.get(Policy, v2.policy_id).parent_id == v1.policy_id


def test_the_gate_refuses_a_burst_of_bad_demonstrations(engine: Engine):
    clock = Clock()
    trainer = _trainer(engine, clock, mode=Mode.POOLED, min_new_pairs=200)
    _crowd(engine, good=3, bad=0)
    (r,) = trainer.step()
    assert r.decided == [(1, "promoted")]
    # a burst: six random demonstrators, twice the good ones' data
    for i in range(6):
        add_session(engine, add_user(engine), 400, seed=200 + i, random_actions=True)
    (r,) = trainer.step()
    assert r.built == 2 and r.decided == [(2, "rejected")]
    v1, v2 = _versions(engine)
    assert v2.successes < v1.successes and v2.decision["reason"].startswith("worse")
    assert v2.decision["current_rate"] == pytest.approx(v1.success_rate)
    with Session(engine) as db:
        current = versions.current_version(db, SCOPE.key)
        assert current is not None and current.number == 1  # the good policy stays
    assert v1.hcc_rate == pytest.approx(12 / 13)


class Killed(BaseException):
    """Stands for the trainer's process dying (not an error the trainer would catch)."""


def test_the_trainer_resumes_after_being_killed_and_duplicates_nothing(engine: Engine):
    clock = Clock()
    _crowd(engine)

    def dies(learner, plan, progress):
        raise Killed

    first = _trainer(engine, clock, evaluator=dies, lease_seconds=60.0)
    with pytest.raises(Killed):
        first.step()  # version 1 stored, killed while evaluating it
    (v,) = _versions(engine)
    assert v.status.value == "evaluating"

    second = _trainer(engine, clock, lease_seconds=60.0)
    assert second.step() == []  # the dead trainer's lease still runs
    clock.t += 61
    (r,) = second.step()
    assert r.decided == [(1, "promoted")] and r.built is None  # resumed, nothing rebuilt
    add_session(engine, add_user(engine), 400, seed=77)
    (r,) = second.step()
    assert r.built == 2
    with Session(engine) as db:
        assert [v.number for v in versions.list_versions(db, SCOPE.key)] == [1, 2]
        assert db.scalar(select(func.count()).select_from(Policy)) == 2
        # one evaluation row per version: the interrupted one was reused
        assert db.scalar(select(func.count()).select_from(Evaluation)) == 2
    # a trainer racing to store a version number already taken stores nothing
    with Session(engine) as db:
        latest = versions.latest_version(db, SCOPE.key)
        assert latest is not None
        db.expunge(latest)
    dup = versions.NewVersion(
        **{**{k: getattr(latest, k) for k in ("scope", "number", "mode", "threshold",
                                              "applied_mode", "after_sample_id",
                                              "through_sample_id", "first_wall_time",
                                              "last_wall_time", "pairs_total", "pairs_new",
                                              "pairs_held", "training_points",
                                              "demonstrators")},
           "parent": None, "kind": "sogp", "params": {}, "snapshot": b"", "points_seen": 0,
           "train_seconds": 0.0, "meta": {}}
    )  # fmt: skip
    assert versions.insert_version(engine, dup, clock()) is None
    with Session(engine) as db:
        assert db.scalar(select(func.count()).select_from(Policy)) == 2


def test_applied_actions_of_the_pool_are_physical_units(engine: Engine):
    u = add_user(engine)
    add_session(engine, u, 30, seed=3)
    pool = PairPool(D_IN, D_OUT)
    for rows in iter_log_rows(engine, SCOPE.sessions(), d_in=D_IN, d_out=D_OUT):
        pool.feed(rows)
    held = pool.pairs()
    assert AIBO_ACTUATION.contains(held.actions[0].astype(float), tol=1e-5)
