"""backend/sim/task.py: one Task for live sessions, the field test, bots and the study.

The central claim: the goalie game people play in a live session is the game the field test
evaluates — from the same location under the same seed, the same start, the same shooter
and the same shot, tick for tick.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from service_client import client, sqlite_url

from backend.bots import AIBO_CONTROLLERS
from backend.loop.arbitration import Source
from backend.sessions.factory import (
    SessionSpec,
    build_loop,
    build_platform,
    episode_location,
    episode_start,
    episode_verdict,
)
from backend.sim import field as fld
from backend.sim.controllers import make_controller
from backend.sim.field_test import run_trial
from backend.sim.spaces import SpaceError
from backend.sim.task import (
    GOALIE_TEST_CONFIG,
    REST_TICKS,
    TASKS,
    Referee,
    TaskSoccer,
    choose_locations,
    game_task,
    get_task,
    location,
    locations,
    n_locations,
    trial_seed,
)
from research import tasks as study_tasks

__all__ = ["client", "sqlite_url"]  # fixtures


def _world(env: TaskSoccer) -> dict[str, tuple[float, ...]]:
    s = env.true_state()
    out = {k: (s[k]["x"], s[k]["y"], s[k]["heading"]) for k in ("robot", "other")}
    out["ball"] = (s["ball"]["x"], s["ball"]["y"], s["ball"]["vx"], s["ball"]["vy"])
    return out


@pytest.mark.parametrize(("where", "trial"), [(3, 0), (11, 1)])
def test_live_goalie_episode_is_the_field_test_trial(where: int, trial: int) -> None:
    """A live goalie session's episode at location L seeded trial_seed(s, L, k) is the field
    test's trial k at L under seed s: same robot, ball and shooter start, same perception
    and action on every tick (so the same shot), same outcome on the same tick."""
    seed = 7
    s = trial_seed(seed, where, trial)
    # The field test's trial, recording what the goalie saw and did.
    seen: list[np.ndarray] = []
    done: list[np.ndarray] = []
    field_ok, field_outcome, field_ticks = run_trial(
        make_controller("goalie"),
        "goalie",
        get_task("goalie").start(where),
        s,
        recorder=lambda p, a, _policy: (seen.append(p.copy()), done.append(a.copy())),
    )
    assert field_outcome in ("saved", "conceded")  # the shooter did shoot
    # The live session: the factory's loop (its platform, its HCC demonstrator) and the
    # episode set-up LiveSession uses for an ``episode_start`` naming location and seed.
    spec = SessionSpec(platform="aibo", task="goalie", demonstrator="hcc", learning=False)
    loop, _, _ = build_loop(spec)
    env = loop.platform
    assert isinstance(env, TaskSoccer)
    loop.reset(seed=s, start=episode_start(spec, 1, where, s))
    # Same start (noise included): replay the field test's reset on the task's platform.
    ref = get_task("goalie").make_platform()
    ref.reset(seed=s, start=get_task("goalie").start(where))
    assert _world(env) == _world(ref)
    assert env.start.other_role == "shooter" and env.opponent is not None
    shot_tick = None
    for t in range(1, field_ticks + 1):
        sample = loop.tick()
        assert sample.source is Source.DEMONSTRATOR
        np.testing.assert_array_equal(sample.perception, seen[t - 1])
        np.testing.assert_array_equal(sample.applied_action, done[t - 1])
        if shot_tick is None and "other_kick_hit" in sample.info["events"]:
            shot_tick = t
        if env.referee.outcome is not None:
            break
    assert shot_tick is not None and env.referee.shot_tick == shot_tick
    assert env.tick == field_ticks
    assert env.referee.verdict() == (field_ok, field_outcome)
    assert episode_verdict(spec, env) is field_ok


def test_goalie_episodes_without_a_location_are_shots_from_each_location_in_turn() -> None:
    spec = SessionSpec(platform="aibo", task="goalie")
    assert [episode_location(spec, n, None) for n in (0, 1, 12, 13)] == [1, 2, 13, 1]
    st = episode_start(spec, 4, None, 0)
    assert st == get_task("goalie").start(5) and st is not None and st.other_role == "shooter"
    # A session's default location, and a requested one, win over the turn.
    at9 = SessionSpec(platform="aibo", task="goalie", start=9)
    assert episode_location(at9, 3, None) == 9 and episode_location(at9, 3, 2) == 2


def test_scorer_episodes_start_at_the_location_or_the_kick_off() -> None:
    spec = SessionSpec(platform="aibo", task="ugs")
    assert episode_location(spec, 0, None) is None
    assert episode_start(spec, 0, None, 0) == fld.Start()
    assert episode_start(spec, 0, 1, 0) == location(1).start
    assert episode_start(SessionSpec(platform="aibo", task="mgs", start=13), 5, None, 0) == (
        location(13).start
    )
    virtual = SessionSpec(platform="virtual", task=None)
    assert episode_start(virtual, 0, None, 0) is None and episode_location(virtual, 0, None) is None
    assert episode_verdict(virtual, build_platform(virtual)) is None
    with pytest.raises(ValueError, match="no start locations"):
        episode_start(virtual, 0, 1, 0)
    for bad in (0, 14, -1):
        with pytest.raises(ValueError, match=r"start location must be 1\.\.13"):
            episode_start(spec, 0, bad, 0)
        with pytest.raises(ValueError, match=r"start location must be 1\.\.13"):
            SessionSpec(platform="aibo", task="ugs", start=bad).check()


def test_start_locations_are_numbered_from_one_in_file_order() -> None:
    locs = locations()
    assert n_locations() == 13 and [loc.index for loc in locs] == list(range(1, 14))
    assert location(1) is locs[0] and location(13) is locs[12]
    assert fld.load_start_locations()[0] == location(1).start
    assert [loc.index for loc in choose_locations([4, 2])] == [4, 2]
    for bad in (0, 14, True, 2.0):
        with pytest.raises(ValueError):
            location(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown locations"):
        choose_locations([0])


def test_registry_is_the_one_list_of_tasks() -> None:
    assert list(TASKS) == ["ugs", "mgs", "goalie"]
    assert [t.trials_per_location for t in TASKS.values()] == [3, 3, 5]
    assert all(t.trial_ticks == 4500 and t.trial_seconds == 150.0 for t in TASKS.values())
    assert [t.game for t in TASKS.values()] == ["score", "score", "goalie"]
    assert get_task("goalie").config == GOALIE_TEST_CONFIG
    assert get_task("goalie").make_opponent().name == "shooter"  # type: ignore[union-attr]
    assert get_task("ugs").make_opponent() is None
    assert get_task("mgs").make_controller().name == "mgs"
    assert game_task("score") is TASKS["ugs"] and game_task("goalie") is TASKS["goalie"]
    with pytest.raises(ValueError, match="unknown task"):
        get_task("striker")
    with pytest.raises(ValueError, match="task must be one of"):
        game_task("dance")
    # The study, the bots and the live sessions read the same registry.
    assert study_tasks.TASKS is TASKS and study_tasks.get_task("mgs") is TASKS["mgs"]
    assert tuple(TASKS) == AIBO_CONTROLLERS


def test_referee_decides_each_game() -> None:
    r = Referee("score")
    assert r.observe(1, [], 0.0) is None and r.verdict() == (False, "timeout")
    assert r.observe(2, ["kick", "goal"], 1.0) == "goal" and r.verdict() == (True, "goal")
    g = Referee("goalie")
    for t in range(1, 30):  # a resting ball before the shot decides nothing
        assert g.observe(t, [], 0.0) is None
    assert g.verdict() == (False, "no_shot")
    g.observe(30, ["other_kick_hit"], 2.0)
    assert g.shot_tick == 30 and g.verdict() == (True, "saved")  # time up after the shot
    for t in range(31, 31 + REST_TICKS - 1):
        assert g.observe(t, [], 0.01) is None
    assert g.observe(31 + REST_TICKS - 1, [], 0.01) == "saved" and g.decided_tick == 45
    assert g.observe(50, ["goal"], 1.0) == "saved"  # the first decision stands
    c = Referee("goalie")
    c.observe(1, ["other_kick_hit"], 2.0)
    assert c.observe(40, ["goal"], 1.0) == "conceded" and c.verdict() == (False, "conceded")
    assert Referee.from_state(c.state()).state() == c.state()
    with pytest.raises(ValueError):
        Referee("tennis")


def test_task_soccer_snapshot_carries_the_shooter_and_the_referee() -> None:
    goalie = make_controller("goalie")
    env = get_task("goalie").make_platform()
    p = env.reset(seed=3, start=get_task("goalie").start(2))
    for _ in range(60):
        p = env.step(goalie.act(p))
    snap = env.snapshot()
    assert env.opponent is not None and snap["task"]["opponent"]["state"] == env.opponent.state
    twin = env.copy()
    assert isinstance(twin, TaskSoccer) and twin.opponent is not env.opponent
    assert twin.opponent is not None and env.opponent is not None
    assert twin.opponent.state == env.opponent.state
    other = get_task("goalie").make_platform()
    other.restore(snap)
    g1, g2, g3 = (make_controller("goalie") for _ in range(3))
    for g in (g1, g2, g3):
        g.state = goalie.state
    pa, pb, pc = p, p, p
    for _ in range(200):
        pa = env.step(g1.act(pa))
        pb = twin.step(g2.act(pb))
        pc = other.step(g3.act(pc))
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(pa, pc)
    assert env.referee.state() == twin.referee.state() == other.referee.state()


def test_a_bad_action_changes_nothing_not_even_the_shooter() -> None:
    env = get_task("goalie").make_platform()
    env.reset(seed=0, start=get_task("goalie").start(1))
    before = env.snapshot()
    with pytest.raises(SpaceError):
        env.step(np.full(10, math.nan))
    assert env.snapshot() == before


def test_tasks_route_lists_every_task_with_1_based_named_locations(client):
    from backend.sim.task import TASKS, locations

    r = client.get("/api/tasks")
    assert r.status_code == 200
    body = r.json()
    assert [t["name"] for t in body] == list(TASKS)
    for t in body:
        task = TASKS[t["name"]]
        assert (t["title"], t["game"], t["trial_seconds"]) == (
            task.title,
            task.game,
            task.trial_seconds,
        )
        assert [loc["index"] for loc in t["start_locations"]] == list(range(1, 14))
        assert [loc["name"] for loc in t["start_locations"]] == [x.name for x in locations()]
