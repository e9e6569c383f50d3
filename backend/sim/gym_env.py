"""Gymnasium environment ``RGame/AiboSoccer-v0``: the AIBO platform as a standard RL/IL env.

Observation: the 24-D perception mapped to [-1, 1] (``AIBO_PERCEPTION.to_unit``), float32.
Action: the 10-D actuation in [-1, 1], mapped back with ``AIBO_ACTUATION.from_unit``.
A data set logged by the service (perception, applied action) therefore trains policies for
this env after the same two maps.

Tasks (``task=`` or ``options={"task": ...}``):

* ``"score"`` (default): reward 1 and ``terminated`` when the ball enters the goal;
* ``"goalie"``: reward -1 and ``terminated`` when the ball enters the goal (a trial that
  reaches the time limit is a save);
* ``"none"``: reward 0, never terminated.

Episodes are truncated after ``max_ticks`` (default 4500 = the thesis' 2.5 min trials).
``options={"start": ...}`` picks the start (a :class:`~backend.sim.field.Start`, a dict of
its fields, or an index into the field-test locations).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION

ENV_ID = "RGame/AiboSoccer-v0"
TASKS = ("score", "goalie", "none")


class AiboSoccerEnv(gym.Env):
    """The AIBO soccer platform behind the Gymnasium API (see module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        task: str = "score",
        max_ticks: int = 4500,
        config: AiboConfig | None = None,
        start: Any = None,
        render_mode: str | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        self.task = task
        self.max_ticks = int(max_ticks)
        self.render_mode = render_mode
        self.default_start = start
        self.platform = AiboSoccer(config)
        self._seeded = False
        self.observation_space = spaces.Box(
            -1.0, 1.0, shape=(len(AIBO_PERCEPTION),), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(len(AIBO_ACTUATION),), dtype=np.float32)

    def _obs(self, s: np.ndarray) -> np.ndarray:
        return np.clip(AIBO_PERCEPTION.to_unit(s), -1.0, 1.0).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        opts = dict(options or {})
        task = opts.pop("task", None)
        if task is not None:
            if task not in TASKS:
                raise ValueError(f"task must be one of {TASKS}")
            self.task = task
        start = opts.pop("start", self.default_start)
        if opts:
            raise ValueError(f"unknown options {sorted(opts)}")
        if seed is None and not self._seeded:
            # First reset without a seed: seed the platform from the env's own generator.
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        s = self.platform.reset(seed=seed, start=start)
        return self._obs(s), self.platform.info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=float)
        if a.shape != self.action_space.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite vector of shape {self.action_space.shape}")
        s = self.platform.step(AIBO_ACTUATION.from_unit(np.clip(a, -1.0, 1.0)))
        info = self.platform.info()
        goal = "goal" in info["events"]
        reward, terminated = 0.0, False
        if self.task == "score" and goal:
            reward, terminated = 1.0, True
        elif self.task == "goalie" and goal:
            reward, terminated = -1.0, True
        truncated = not terminated and self.platform.tick >= self.max_ticks
        return self._obs(s), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from backend.sim.render import render_image

        return np.asarray(render_image(self.platform))
