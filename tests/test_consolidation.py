"""The temporal ROGER's consolidation step: in the learner (``consolidate``), in the
background of a worker process (backend/sessions/consolidation.py), and its server-wide cap."""

from __future__ import annotations

import logging
import sys
import time

import numpy as np
import pytest

from backend.core.config import Settings
from backend.crowd.learning import train
from backend.learners.registry import learner_class, live_config, load_learner
from backend.learners.roger_temporal import ROGERTemporal
from backend.sessions import consolidation
from backend.sessions.consolidation import BackgroundConsolidation, ConsolidationSlots
from backend.sessions.learner_process import ProcessLearner

SETTINGS = {"gate_power": 0.3, "stay": 0.9, "transition_beta": 1.0}


def _aliased_stream(seed: int = 0, D: int = 8, runs: int = 12, run_len: int = 20):
    """Two maps over the same inputs (y = sin(3 x0) ± 0.6) in alternating runs: online, the
    first expert takes both (tests/test_split_refinement.py)."""
    rng = np.random.default_rng(seed)
    X, Y, B = [], [], []
    for r in range(runs):
        b = 0 if r < 2 else r % 2
        x = 0.1 * rng.normal(size=(run_len, D))
        y = np.sin(3 * x[:, :1]) + (0.6 if b == 0 else -0.6) + 0.02 * rng.normal(size=(run_len, 1))
        X.append(x)
        Y.append(y)
        B += [b] * run_len
    return np.vstack(X), np.vstack(Y), np.array(B)


def _learner(window: int | None = None, settings: dict | None = SETTINGS) -> ROGERTemporal:
    X, _, _ = _aliased_stream()
    cfg = ROGERTemporal.Config(w=0.5, noise=0.3, window=window or len(X), consolidation=settings)
    return ROGERTemporal(X.shape[1], 1, cfg, seed=0)


def _experts(model: ROGERTemporal) -> int:
    return len(model.particles_[model.best_particle()].experts)


def test_consolidate_splits_the_merged_expert_and_recounts_its_transitions() -> None:
    X, Y, _ = _aliased_stream()
    model = _learner()
    assert model.consolidates
    model.update_many(X, Y)
    assert _experts(model) == 1  # online, one expert holds both maps
    report = model.consolidate()
    assert report is not None and report["splits"] >= 1 and report["gain"] > 0
    lineages, T = model.transition_matrix()
    assert len(lineages) == _experts(model) >= 2 == T.shape[0]
    # Both experts' rows now count the switches between the alternating runs.
    counts = model.particles_[model.best_particle()].trans
    assert all(sum(c for k, c in counts[j].items() if k != j) >= 4 for j in lineages)
    model.begin_episode()
    assert np.isfinite(model.predict(X[0])[0]).all()


def test_no_consolidation_without_settings_data_or_a_full_window() -> None:
    X, Y, _ = _aliased_stream()
    plain = _learner(settings=None)
    assert not plain.consolidates and plain.consolidate() is None
    fresh = _learner()
    assert fresh.consolidate() is None  # nothing learned yet
    short = _learner(window=50)
    short.update_many(X, Y)
    before = _experts(short)
    assert short.consolidate() is None  # older points than the window holds
    assert _experts(short) == before
    assert fresh.consolidates and not fresh.consolidation_ready()
    assert short.consolidates and not short.consolidation_ready()
    full = _learner()
    full.update_many(X, Y)
    assert full.consolidation_ready()


def test_a_session_past_its_window_copies_nothing_and_says_so(caplog) -> None:
    """Once a session has learned more than the window holds, a request starts no job
    (no copy of the learner, no process), counts as skipped, frees its slot, and is
    logged once."""
    X, Y, _ = _aliased_stream()
    bg = BackgroundConsolidation()
    short = _learner(window=50)
    short.update_many(X, Y)
    assert not bg.start(short) and not bg.running and bg._proc is None
    assert bg.state.skipped == 1 and bg.state.done == 0
    caplog.set_level(logging.INFO, logger="backend.sessions.learner_process")
    slots = ConsolidationSlots(every=60, concurrent=1)
    p = ProcessLearner(_learner(window=50), slots)
    try:
        for x, y in zip(X[:180], Y[:180], strict=True):  # three requests, every 60 pairs
            p.update(x, y)
            p.predict(X[0])
        state = p.consolidation_state
        assert state.skipped == 3 and state.done == 0 and not state.running, state
        assert p.introspect()["consolidation"]["skipped"] == 3
    finally:
        p.close()
    assert slots.try_take()  # given back each time
    skipped = [r for r in caplog.records if "consolidation skipped" in r.getMessage()]
    assert len(skipped) == 1


def test_the_setting_is_a_bounded_config_that_saves_and_loads(tmp_path) -> None:
    X, Y, _ = _aliased_stream()
    model = _learner()
    model.update_many(X, Y)
    model.consolidate()
    path = tmp_path / "m.npz"
    model.save(path)
    loaded = load_learner(path)
    assert loaded.config.consolidation == model.config.consolidation
    assert loaded.consolidates and _experts(loaded) == _experts(model)
    # A stranger's settings are held to bounds like every other field.
    live_config("roger_temporal", {"consolidation": SETTINGS})
    bad_settings = (
        {"stay": 1.0},
        {"gate_power": float("nan")},
        {"rounds": 99},
        {"nope": 1},
        {"max_experts": 201},  # beyond the live cap on experts
        {"max_experts": None},  # no cap at all
    )
    for bad in bad_settings:
        with pytest.raises(ValueError):
            live_config("roger_temporal", {"consolidation": bad})
    with pytest.raises(ValueError):
        learner_class("roger_temporal").Config(consolidation="yes")


def _wait(bg: BackgroundConsolidation, live: ROGERTemporal, seconds: float = 60.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        swapped = bg.step()
        if swapped is not None or not bg.running:
            return swapped
        time.sleep(0.01)
    raise AssertionError("the consolidation did not finish")


def test_background_job_catches_up_the_updates_that_arrived_meanwhile() -> None:
    X, Y, _ = _aliased_stream()
    live = _learner(window=2 * len(X))
    live.update_many(X[:200], Y[:200])
    bg = BackgroundConsolidation()
    assert bg.start(live) and bg.running
    assert not bg.start(live)  # one job at a time
    for x, y in zip(X[200:], Y[200:], strict=True):  # the session goes on meanwhile
        live.update(x, y)
        bg.record(x, y)
    fresh = _wait(bg, live)
    assert fresh is not None and fresh is not live
    assert fresh.n_seen_ == live.n_seen_ == len(X)  # nothing lost, nothing twice
    assert bg.state.done == 1 and bg.state.failed == 0 and not bg.running
    assert bg.state.last["replayed"] == len(X) - 200
    assert bg.state.last["splits"] >= 1 and _experts(fresh) > _experts(live)
    assert np.array_equal(fresh.win_X_[: len(X)], live.win_X_[: len(X)])


def test_a_failed_or_abandoned_job_leaves_the_live_learner_as_it_was(monkeypatch) -> None:
    X, Y, _ = _aliased_stream()
    live = _learner()
    live.update_many(X, Y)
    bg = BackgroundConsolidation()
    monkeypatch.setattr(
        consolidation, "_job_command", lambda: ([sys.executable, "-c", "raise SystemExit(3)"], None)
    )
    assert bg.start(live)
    assert _wait(bg, live) is None
    assert bg.state.failed == 1 and bg.state.done == 0 and not bg.running
    monkeypatch.undo()
    monkeypatch.setattr(consolidation, "MAX_BACKLOG", 3)
    assert bg.start(live)
    for x, y in zip(X[:4], Y[:4], strict=True):
        bg.record(x, y)
    assert bg.state.failed == 2 and not bg.running and bg.step() is None
    assert not _learner(settings=None).consolidates
    assert not bg.start(_learner(settings=None))  # nothing to consolidate


def test_slots_cap_the_server_and_are_given_back() -> None:
    with pytest.raises(ValueError):
        ConsolidationSlots(-1)
    slots = ConsolidationSlots(every=40, concurrent=1)
    X, Y, _ = _aliased_stream()
    a = b = None
    try:
        a = ProcessLearner(_learner(), slots)
        b = ProcessLearner(_learner(), slots)
        for x, y in zip(X[:40], Y[:40], strict=True):
            a.update(x, y)
            b.update(x, y)
        a.predict(X[0])
        b.predict(X[0])
        assert a.consolidation_state.running  # a asked first and holds the one slot
        assert not b.consolidation_state.running
        deadline = time.monotonic() + 60
        while a.consolidation_state.running and time.monotonic() < deadline:
            a.predict(X[0])
            time.sleep(0.02)
        assert a.consolidation_state.done == 1
        b.update(X[40], Y[40])  # the slot is free again: b's next update asks
        b.predict(X[0])
        assert b.consolidation_state.running
        b.close()  # closing while it runs gives the slot back
        assert slots.try_take()
        slots.give_back()
        info = a.introspect()
        assert info["consolidation"]["done"] == 1
        assert info["points_seen"] == a.n_seen_ == 40
    finally:
        for p in (a, b):
            if p is not None:
                p.close()


def test_the_crowd_trainer_consolidates_what_it_trains() -> None:
    X, Y, _ = _aliased_stream()
    model, plain = _learner(), _learner(settings=None)
    train(model, X, Y)
    train(plain, X, Y)
    assert _experts(plain) == 1 < _experts(model)


def test_the_tutelage_protocol_consolidates_on_the_live_schedule() -> None:
    from research.consolidation_schedule import CONSOLIDATE_EVERY, Consolidation

    assert Settings().consolidate_every_pairs == CONSOLIDATE_EVERY
    X, Y, _ = _aliased_stream()
    model = _learner()
    schedule = Consolidation(model, every=100)
    for i, (x, y) in enumerate(zip(X, Y, strict=True)):
        model.update(x, y)
        schedule.learned(True)
        schedule.learned(False)  # a tick the learner drove: not a pair
        if i == 98:
            assert schedule.reports == []
    assert len(schedule.reports) == len(X) // 100 == 2
    assert all(r is not None for r in schedule.reports)
    plain = Consolidation(_learner(settings=None), every=1)
    plain.learned(True)
    assert plain.reports == []


def test_a_session_consolidates_when_the_teacher_lets_go(caplog) -> None:
    caplog.set_level(logging.INFO, logger="backend.sessions.learner_process")
    X, Y, _ = _aliased_stream()
    slots = ConsolidationSlots(every=10_000, idle_seconds=0.3, idle_min_pairs=30)
    p = ProcessLearner(_learner(), slots)
    try:
        for x, y in zip(X[:29], Y[:29], strict=True):
            p.update(x, y)
        time.sleep(0.4)
        p.predict(X[0])
        p.predict(X[0])
        assert not p.consolidation_state.running  # 29 pairs: too few to bother
        p.update(X[29], Y[29])
        p.predict(X[0])
        p.predict(X[0])
        assert not p.consolidation_state.running  # the teacher has only just let go
        time.sleep(0.4)
        p.predict(X[0])  # idle long enough: this asks, the next reply tells
        p.predict(X[0])
        assert p.consolidation_state.running
        deadline = time.monotonic() + 60
        while p.consolidation_state.running and time.monotonic() < deadline:
            time.sleep(0.05)
            p.predict(X[0])
        assert p.consolidation_state.done == 1
    finally:
        p.close()
    assert slots.try_take()
    # the server's log tells an operator (the worker process logs nowhere)
    lines = [r.getMessage() for r in caplog.records]
    assert any(m.endswith("consolidation started") for m in lines), lines
    done = [m for m in lines if "consolidation 1 swapped in: experts " in m]
    assert len(done) == 1 and "updates replayed" in done[0], lines


def test_the_tutelage_schedule_also_consolidates_when_the_teacher_lets_go() -> None:
    from research.consolidation_schedule import Consolidation

    X, Y, _ = _aliased_stream()
    model = _learner()
    schedule = Consolidation(model, every=10_000, idle_ticks=5, idle_min_pairs=30)
    for x, y in zip(X[:30], Y[:30], strict=True):
        model.update(x, y)
        schedule.learned(1)
    for _ in range(4):
        schedule.learned(0)
    assert schedule.reports == []
    schedule.learned(0)
    assert len(schedule.reports) == 1
    for _ in range(20):  # nothing new taught since: no more
        schedule.learned(0)
    assert len(schedule.reports) == 1


@pytest.mark.parametrize("every", [0, 100])
def test_the_batch_protocol_consolidates_once_or_on_the_live_schedule(monkeypatch, every):
    import dataclasses

    from research import train_batch

    settings = dataclasses.replace(
        train_batch.training_settings("mgs", "roger_temporal"), consolidate_every=every
    )
    monkeypatch.setattr(train_batch, "training_settings", lambda task, kind: settings)
    calls = []
    real = ROGERTemporal.consolidate

    def counting(self):
        calls.append(self.n_seen_)
        return real(self)

    monkeypatch.setattr(ROGERTemporal, "consolidate", counting)
    demos = train_batch.record_demonstrations("mgs", 1005, locations=[5], max_ticks=450)
    learner, n, _ = train_batch.train_on(demos, "roger_temporal", 0)
    assert learner.n_seen_ == n > 300
    if every == 0:
        assert calls == [n]  # once, after everything
    else:  # every 100 pairs, and once more at the end (at least 30 since the last)
        expected = list(range(100, n + 1, 100))
        if n - expected[-1] >= 30:
            expected.append(n)
        assert calls == expected


def _two_regions(n: int = 120, D: int = 4, seed: int = 1):
    """Inputs around x0 = -1 map to +0.8, around x0 = +1 to -0.8; runs of 30 alternate."""
    rng = np.random.default_rng(seed)
    X = 0.1 * rng.normal(size=(n, D))
    side = np.repeat(np.arange(n // 30) % 2, 30)
    X[:, 0] += np.where(side == 0, -1.0, 1.0)
    Y = np.where(side == 0, 0.8, -0.8)[:, None] + 0.02 * rng.normal(size=(n, 1))
    return X, Y, rng


def _active_mean(model: ROGERTemporal, x: np.ndarray) -> float:
    """The output the active expert (the belief's argmax) predicts at ``x``."""
    experts = {e.lineage: e for e in model.particles_[model.best_particle()].experts}
    active = model.active_expert()
    assert active in experts, "the belief names no expert of the model"
    return float(model._gp_mean_var(x, experts[active])[0][0])


@pytest.mark.parametrize("recent", [consolidation.RELOCALISE_INPUTS, 0])
def test_the_swapped_learner_relocalises_on_the_last_perceptions(monkeypatch, recent) -> None:
    # The teacher let go with the robot at the +0.8 side; while the job runs the robot plays
    # on its own at the -0.8 side (predictions only, no updates). The consolidated copy's
    # belief is as old as the job: it must follow the last second before it serves.
    monkeypatch.setattr(consolidation, "RELOCALISE_INPUTS", recent)
    X, Y, rng = _two_regions()
    live = ROGERTemporal(
        X.shape[1],
        1,
        ROGERTemporal.Config(w=0.5, noise=0.1, window=4 * len(X), consolidation=SETTINGS),
        seed=0,
    )
    live.update_many(X, Y)
    x_here = X[0].copy()  # the +0.8 side
    live.update(x_here, Y[0])
    assert _active_mean(live, x_here) == pytest.approx(0.8, abs=0.2)
    bg = BackgroundConsolidation()
    assert bg.start(live)
    x_there = X[30] + 0.02 * rng.normal(size=X.shape[1])  # the -0.8 side
    for _ in range(40):
        live.predict(x_there)
        bg.observe(x_there)
    assert _active_mean(live, x_there) == pytest.approx(-0.8, abs=0.2)
    fresh = _wait(bg, live)
    assert fresh is not None
    if recent:
        assert _active_mean(fresh, x_there) == pytest.approx(-0.8, abs=0.2)
    else:  # without it the copy still believes what it did when the job started
        assert fresh.active_expert() == -1 or _active_mean(fresh, x_there) > 0
