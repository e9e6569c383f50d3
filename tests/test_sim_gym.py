import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import backend.sim  # noqa: F401  (registers the env)
from backend.sim.aibo import CHIN_ANCHOR
from backend.sim.field import GOAL_LINE_X, Start
from backend.sim.gym_env import ENV_ID, AiboSoccerEnv


def test_registered_and_passes_the_gymnasium_checker():
    env = gym.make(ENV_ID)
    assert env.observation_space.shape == (24,) and env.action_space.shape == (10,)
    assert np.all(env.observation_space.low == -1) and np.all(env.action_space.high == 1)
    check_env(env.unwrapped, skip_render_check=True)


def _kick_action():
    a = np.zeros(10, dtype=np.float32)
    a[3] = 2 * (-1.3 + 1.309) / 1.309 - 1  # neck tilt target -1.3 rad on the unit scale
    a[9] = 1.0
    return a


def test_score_task_rewards_and_terminates_on_goal():
    env = AiboSoccerEnv(task="score")
    x0 = GOAL_LINE_X - 2.0
    start = Start(robot_x=x0, ball_x=x0 + CHIN_ANCHOR[0])
    obs, info = env.reset(seed=0, options={"start": start})
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    total, done, n = 0.0, False, 0
    while not done and n < 200:
        obs, r, term, trunc, info = env.step(_kick_action() if n == 0 else np.zeros(10))
        total += r
        done = term or trunc
        n += 1
    assert term and total == 1.0 and "goal" in info["events"]


def test_goalie_task_and_truncation_and_bad_input():
    env = AiboSoccerEnv(task="goalie", max_ticks=5)
    env.reset(seed=1)
    for _ in range(4):
        _, r, term, trunc, _ = env.step(np.zeros(10))
        assert not trunc and r == 0.0
    _, _, term, trunc, _ = env.step(np.zeros(10))
    assert trunc and not term
    with pytest.raises(ValueError):
        env.step(np.zeros(3))
    with pytest.raises(ValueError):
        env.reset(options={"task": "dance"})
    with pytest.raises(ValueError):
        env.reset(options={"colour": "red"})


def test_rgb_render():
    env = AiboSoccerEnv(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
