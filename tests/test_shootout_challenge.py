"""The shootout challenge's core (backend/sim/shootout.py, backend/loop/shootout.py): a
scripted person against a crowd policy, two robots on one field, scored shot by shot.

- a scripted shooter (the UGS hand-coded controller) against a crowd goalie gives the same
  score under the same seed, shot for shot the research shootout's (thesis §5.4.2);
- the crowd policy plays the role it learned and drives the second robot on its own
  perception; a person keeping goal against a crowd scorer is scored by saves;
- the live loop (the session's spec, a person's held actions, the match deciding each
  shot) gives what the headless core gives.
"""

from __future__ import annotations

import numpy as np
import pytest
from shootout_crowd import Still, crowd_learner, crowd_snapshot

from backend.loop import ControlMode
from backend.loop.policy import LearnedPolicy
from backend.loop.shootout import ShootoutMatch
from backend.sessions.factory import build_loop, episode_start, episode_verdict
from backend.sessions.shootouts import shootout_spec
from backend.sim import field as fld
from backend.sim.controllers import make_controller
from backend.sim.shootout import (
    ShootoutPlan,
    ShootoutScore,
    ShootoutSoccer,
    crowd_role,
    play_shootout,
    role_of_game,
    shootout_start,
)
from backend.sim.task import GOALIE_X, location, trial_seed
from research.shootout import run_shot
from research.shootout import shootout_start as research_start


def _goalie() -> LearnedPolicy:
    return LearnedPolicy(crowd_learner("goalie"), name="crowd goalie")


def test_a_scripted_shooter_against_the_crowd_goalie_scores_deterministically():
    plan = ShootoutPlan.draw("scorer", 5, seed=3)
    assert plan == ShootoutPlan.draw("scorer", 5, seed=3)  # the same seed, the same shots
    assert len(set(plan.locations)) == 5 and plan.shot_ticks == 900
    a = play_shootout(plan, make_controller("ugs"), _goalie())
    b = play_shootout(plan, make_controller("ugs"), _goalie())
    assert a.to_dict() == b.to_dict()
    assert a.over and a.played == 5 and a.human_points == a.goals
    assert a.human_points + a.robot_points == 5
    assert a.winner == ("human" if a.goals > 2 else "robot")
    for k, o in enumerate(a.outcomes):
        assert o.location == plan.locations[k]
        assert o.seed == trial_seed(3, plan.locations[k], k)
        assert o.goal or o.ticks == plan.shot_ticks  # a shot ends on its goal or its time
        # shot for shot the research shootout (scorer vs goalie from the same start, seed)
        goal, ticks, _, _ = run_shot(
            make_controller("ugs"),
            _goalie(),
            research_start(location(o.location)),
            o.seed,
            max_ticks=plan.shot_ticks,
        )
        assert (goal, ticks) == (o.goal, o.ticks)
    # the score so far is the person's goals against the robot's saves
    assert a.to_dict()["shots"] == [o.to_dict() for o in a.outcomes]


class _Recording:
    """An opponent that records what it saw and did."""

    def __init__(self, inner: LearnedPolicy) -> None:
        self.inner, self.seen, self.did = inner, [], []

    def act(self, perception: np.ndarray) -> np.ndarray:
        a = self.inner.act(perception)
        self.seen.append(np.array(perception))
        self.did.append(np.array(a))
        return a


def test_the_crowd_policy_drives_the_second_robot_on_what_it_sees():
    plan = ShootoutPlan.draw("scorer", 1, seed=5)
    goalie = _Recording(_goalie())
    env = ShootoutSoccer(goalie)
    env.reset(seed=plan.shot_seed(0), start=plan.start(0))
    assert env.start.other_role == "goalie"
    hcc = make_controller("ugs")
    p = env.perception()
    for t in range(300):
        before = env.other_perception()
        p = env.step(hcc.act(p))
        # it acted on the second robot's own view of that instant, before the step
        assert np.array_equal(goalie.seen[t], before)
        assert np.array_equal(env.other.action, env._action(goalie.did[t]))
    assert len(goalie.did) == 300
    assert np.abs(np.array(goalie.did)).max() > 0.1  # it moves (head, legs)
    assert not np.array_equal(goalie.seen[0], env.perception())  # not our robot's view
    # a snapshot carries the shot's goal; a copy goes on the same
    c = env.copy()
    p1, p2 = env.step(np.zeros(10)), c.step(np.zeros(10))
    assert np.array_equal(p1, p2) and c.goal == env.goal


def test_the_person_keeps_goal_against_the_crowd_scorer():
    assert role_of_game("goalie") == "goalie" and role_of_game("score") == "scorer"
    assert crowd_role("scorer") == "goalie" and crowd_role("goalie") == "scorer"
    plan = ShootoutPlan.draw("goalie", 4, seed=11, shot_seconds=20)
    s = plan.start(0)
    loc = location(plan.locations[0]).start
    # our robot keeps goal as in the goalie field test; the crowd scorer starts where the
    # score field test puts the scorer, the ball on its spot
    assert (s.robot_x, s.robot_y, s.robot_heading) == (GOALIE_X, 0.0, pytest.approx(np.pi))
    assert (s.other_x, s.other_y, s.ball_x, s.ball_y) == (
        loc.robot_x, loc.robot_y, loc.ball_x, loc.ball_y,
    )  # fmt: skip
    assert s.other_role == "scorer"
    scorer = LearnedPolicy(crowd_learner("ugs"), name="crowd scorer")
    idle = play_shootout(plan, Still(), scorer)
    assert idle.to_dict() == play_shootout(plan, Still(), scorer).to_dict()
    # the person's points are their saves; the hand-coded keeper saves at least as many
    keeper = play_shootout(plan, make_controller("goalie"), scorer)
    assert idle.human_points == idle.saves and idle.robot_points == idle.goals
    assert keeper.saves >= idle.saves
    # even the HCC scorer as the second robot scores on an empty-handed keeper: the crowd
    # scorer's role is real
    assert play_shootout(plan, Still(), make_controller("ugs")).goals >= 1


def test_plans_are_bounded():
    with pytest.raises(ValueError, match="shots"):
        ShootoutPlan.draw("scorer", 0)
    with pytest.raises(ValueError, match="shots"):
        ShootoutPlan.draw("scorer", 14)
    with pytest.raises(ValueError, match="shot_seconds"):
        ShootoutPlan.draw("scorer", 3, shot_seconds=4)
    with pytest.raises(ValueError, match="human_role"):
        ShootoutPlan.draw("referee", 3)
    with pytest.raises(ValueError, match="once"):
        ShootoutPlan("scorer", (2, 2), 0)
    with pytest.raises(ValueError, match="unknown locations"):
        ShootoutPlan("scorer", (0,), 0)
    score = ShootoutScore(ShootoutPlan("goalie", (1,), 0))
    score.record(False, 10)
    assert score.over and score.winner == "human" and score.human_points == 1
    with pytest.raises(ValueError, match="played"):
        score.record(True, 1)
    with pytest.raises(ValueError, match="other_role"):
        fld.Start(other_x=1.0, other_y=0.0, other_heading=0.0, other_role="referee")
    assert shootout_start(3, "scorer").other_role == "goalie"


def test_the_live_loop_plays_the_shots_as_the_core_does():
    """The session's path: its spec, its loop (the person's learner never learns nor acts),
    the person's held actions (here the UGS controller's, submitted each frame), and the
    match deciding each shot, starting the next from its seed."""
    plan = ShootoutPlan.draw("scorer", 3, seed=21, shot_seconds=12)
    spec = shootout_spec(plan, crowd_snapshot("goalie"), hold_max_age=30)
    spec.check()
    loop, human, _ = build_loop(spec)
    assert human is not None and isinstance(loop.platform, ShootoutSoccer)
    match = ShootoutMatch(plan)
    hcc = make_controller("ugs")
    ends, frames, shot = [], 0, 0
    while True:
        human.submit(hcc.act(loop.perception), loop.frame, ControlMode.HOLD)
        tick = loop.tick()
        frames += 1
        assert tick.source.value == "demonstrator" and not tick.learned
        end = match.after_tick(loop.platform, frames, frames >= plan.shot_ticks)
        if end is None:
            continue
        assert end.success == episode_verdict(spec, loop.platform) == end.outcome.goal
        ends.append(end)
        if end.over:
            break
        shot += 1
        assert end.next_seed == plan.shot_seed(shot)
        loop.reset(seed=end.next_seed, start=episode_start(spec, shot, None, end.next_seed))
        human.reset()
        hcc.reset()
        frames = 0
    assert [e.over for e in ends] == [False, False, True]
    assert match.after_tick(loop.platform, 1, True) is None  # nothing after the last shot
    headless = play_shootout(plan, make_controller("ugs"), _goalie())
    assert match.score.to_dict() == headless.to_dict()
    assert loop.updates == 0  # nothing learned from a challenge
