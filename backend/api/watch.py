"""Watching a saved policy play, for the admin dashboard: a stepped episode in memory.

Each watch holds its own game of the task (:meth:`backend.sim.task.Task.make_platform`:
the field test's noise, shooter and referee), started from a field-test location, and the
policy as a
:class:`~backend.loop.policy.LearnedPolicy`. ``step(n)`` advances ``n`` ticks and returns
what the robot perceived (the player's view) next to the true-world debug render
(:func:`backend.sim.render.render_png`), which only admins ever see. At most
``max_watches`` are kept; starting another forgets the oldest.
"""

from __future__ import annotations

import base64
import itertools
import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from backend.loop.policy import LearnedPolicy
from backend.sessions.snapshot import learner_from_bytes
from backend.sim.render import render_png
from backend.sim.task import GAMES, game_task, location


class Watch:
    """One episode of a policy from a start location (not thread-safe; the runner locks)."""

    def __init__(self, watch_id: int, policy_id: int, snapshot: bytes, task: str,
                 location_index: int, seed: int) -> None:  # fmt: skip
        if task not in GAMES:
            raise ValueError(f"task must be one of {GAMES}, got {task!r}")
        t = game_task(task)
        loc = location(location_index)
        self.id = watch_id
        self.policy_id = policy_id
        self.task = task
        self.location = loc.index
        self.policy = LearnedPolicy(learner_from_bytes(snapshot), name=f"policy {policy_id}")
        self.env = t.make_platform()
        self.perception = np.asarray(self.env.reset(seed=seed, start=t.start(loc)), dtype=float)
        self.action = np.zeros(10)
        self.tick = 0
        self.events: list[str] = []
        self.goals = 0

    def step(self, n: int) -> None:
        for _ in range(n):
            self.action = np.asarray(self.policy.act(self.perception), dtype=float)
            self.perception = np.asarray(self.env.step(self.action), dtype=float)
            self.tick += 1
            self.events = list(self.env.info()["events"])
            self.goals += "goal" in self.events

    def view(self) -> dict[str, Any]:
        png = base64.b64encode(render_png(self.env)).decode()
        return {
            "id": self.id,
            "policy_id": self.policy_id,
            "task": self.task,
            "location": self.location,
            "tick": self.tick,
            "perception": self.perception.tolist(),
            "action": self.action.tolist(),
            "confidence": float(self.policy.last_confidence),
            "events": self.events,
            "goals": self.goals,
            "world_png": f"data:image/png;base64,{png}",
        }


class WatchRunner:
    """The admin's open watches, newest last (thread-safe)."""

    def __init__(self, max_watches: int = 4) -> None:
        self.max_watches = max_watches
        self._watches: OrderedDict[int, Watch] = OrderedDict()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def start(self, policy_id: int, snapshot: bytes, task: str, location: int,
              seed: int) -> dict[str, Any]:  # fmt: skip
        w = Watch(next(self._ids), policy_id, snapshot, task, location, seed)
        with self._lock:
            self._watches[w.id] = w
            while len(self._watches) > self.max_watches:
                self._watches.popitem(last=False)
            return w.view()

    def step(self, watch_id: int, n: int) -> dict[str, Any] | None:
        with self._lock:
            w = self._watches.get(watch_id)
            if w is None:
                return None
            w.step(n)
            return w.view()
