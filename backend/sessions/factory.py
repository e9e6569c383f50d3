"""What a play session is made of, and how its parts are built from a request.

A :class:`SessionSpec` names the platform (``aibo`` or ``virtual``), the task (the hand-coded
controller the task is about: ``ugs``, ``mgs``, ``goalie``; it also drives the HGC/HCC
demonstrators and picks the start configurations), the demonstrator kind, the learner kind
and hyper-parameters, whether it learns at all, τ, learn-from-default, the seed and the
default start location.
:func:`build_loop` turns it into a ready :class:`~backend.loop.DoggedLoop` (reset to the
first episode); :func:`episode_start` gives the start configuration of each episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import learner_class, live_config
from backend.loop import (
    ControllerDemonstrator,
    Demonstrator,
    DoggedLoop,
    HumanDemonstrator,
    HumanGatedController,
    NullDemonstrator,
)
from backend.sessions.learner_process import ProcessLearner
from backend.sessions.snapshot import learner_from_bytes
from backend.sim.aibo import AiboSoccer
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.controllers import make_controller
from backend.sim.field import goalie_start, load_start_locations
from backend.sim.platform import Platform
from backend.sim.spaces import Space
from backend.sim.virtual import VIRTUAL_ACTUATION, VIRTUAL_PERCEPTION, VirtualPlatform

PLATFORMS = ("aibo", "virtual")
TASKS = ("ugs", "mgs", "goalie")
DEMONSTRATORS = ("human", "hgc", "hcc", "none")
# The thesis' trials last 2.5 minutes; the server's clock ends each one (LiveSession).
DEFAULT_TRIAL_SECONDS = 150.0
TRIAL_SECONDS_RANGE = (1.0, 3600.0)


@dataclass(frozen=True)
class SessionSpec:
    """A play session's configuration (validated by :meth:`check`)."""

    platform: str = "aibo"
    task: str | None = "ugs"
    demonstrator: str = "human"
    learner_kind: str = "sogp"
    learner_params: dict[str, Any] = field(default_factory=dict)
    tau: float = 0.1
    learn_from_default: bool = False
    seed: int = 0
    start: int | None = None
    hold_max_age: int | None = 30
    snapshot_every: int = 30
    trial_seconds: float = DEFAULT_TRIAL_SECONDS
    learning: bool = True  # off: the learner only predicts (DoggedLoop ``learning``)

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.platform not in PLATFORMS:
            raise ValueError(f"platform must be one of {PLATFORMS}, got {self.platform!r}")
        if self.platform == "aibo" and self.task not in TASKS:
            raise ValueError(f"task must be one of {TASKS} on aibo, got {self.task!r}")
        if self.demonstrator not in DEMONSTRATORS:
            raise ValueError(f"demonstrator must be one of {DEMONSTRATORS}")
        if self.platform != "aibo" and self.demonstrator in ("hgc", "hcc"):
            raise ValueError("hand-coded demonstrators need the aibo platform")
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError("tau must be in [0, 1]")
        lo, hi = TRIAL_SECONDS_RANGE
        if not lo <= self.trial_seconds <= hi:  # also refuses NaN
            raise ValueError(f"trial_seconds must be in [{lo:g}, {hi:g}], got {self.trial_seconds}")
        if self.start is not None:
            n = len(load_start_locations())
            if self.platform != "aibo" or not 0 <= self.start < n:
                raise ValueError(f"start must be a start-location index 0..{n - 1} on aibo")
        live_config(self.learner_kind, self.learner_params)  # bounds: learners/registry.py


def build_platform(spec: SessionSpec) -> Platform:
    return AiboSoccer() if spec.platform == "aibo" else VirtualPlatform()


def build_learner(spec: SessionSpec, platform: Platform, snapshot: bytes | None = None) -> Learner:
    """A fresh learner for the platform's spaces, or the one saved in ``snapshot``."""
    klass = learner_class(spec.learner_kind)
    n_in, n_out = len(platform.perception_space), len(platform.actuation_space)
    if snapshot is None:
        return klass(n_in, n_out, klass.Config(**spec.learner_params), spec.seed)
    learner = learner_from_bytes(snapshot)
    if (learner.kind, learner.in_dim, learner.out_dim) != (spec.learner_kind, n_in, n_out):
        raise ValueError(
            f"policy is a {learner.kind} {learner.in_dim}->{learner.out_dim} learner; the "
            f"session needs {spec.learner_kind} {n_in}->{n_out}"
        )
    return learner


def build_demonstrator(
    spec: SessionSpec, platform: Platform
) -> tuple[Demonstrator, HumanDemonstrator | None, HumanGatedController | None]:
    """The loop's demonstrator, plus the handles the wire protocol feeds (human / HGC)."""
    if spec.demonstrator == "human":
        human = HumanDemonstrator(platform.actuation_space, max_age=spec.hold_max_age)
        return human, human, None
    if spec.demonstrator == "hgc":
        assert spec.task is not None
        hgc = HumanGatedController(make_controller(spec.task))
        return hgc, None, hgc
    if spec.demonstrator == "hcc":
        assert spec.task is not None
        return ControllerDemonstrator(make_controller(spec.task)), None, None
    return NullDemonstrator(), None, None


def episode_start(spec: SessionSpec, episode: int, start: int | None, seed: int) -> Any:
    """Start configuration for ``platform.reset``: goalie trials shoot the ball from a
    seeded random spot; otherwise a start-location index (the session's default if None)."""
    if spec.platform != "aibo":
        if start is not None:
            raise ValueError(f"the {spec.platform} platform has no start locations")
        return None
    if spec.task == "goalie" and start is None:
        rng = np.random.default_rng([seed, episode])
        return goalie_start(float(rng.uniform(-0.5, 1.0)), float(rng.uniform(-0.8, 0.8)))
    idx = spec.start if start is None else start
    if idx is None:
        return None
    locs = load_start_locations()
    if not 0 <= idx < len(locs):
        raise ValueError(f"start index {idx} out of range 0..{len(locs) - 1}")
    return idx


def build_loop(
    spec: SessionSpec, snapshot: bytes | None = None, *, own_process: bool = False
) -> tuple[DoggedLoop, HumanDemonstrator | None, HumanGatedController | None]:
    """A loop for ``spec`` (learner from ``snapshot`` if given), reset to episode 0;
    with ``own_process`` the learner runs in a worker process (:class:`ProcessLearner`)."""
    spec.check()
    platform = build_platform(spec)
    learner: Any = build_learner(spec, platform, snapshot)
    if own_process:
        learner = ProcessLearner(learner)
    demo, human, hgc = build_demonstrator(spec, platform)
    loop = DoggedLoop(
        platform,
        learner,
        demo,
        tau=spec.tau,
        learn_from_default=spec.learn_from_default,
        snapshot_every=spec.snapshot_every,
        learning=spec.learning,
    )
    loop.reset(seed=spec.seed, start=episode_start(spec, 0, None, spec.seed))
    return loop, human, hgc


def platform_spaces(platform: str) -> tuple[Space, Space]:
    """(perception, actuation) spaces of a platform name, without building it."""
    if platform == "aibo":
        return AIBO_PERCEPTION, AIBO_ACTUATION
    if platform == "virtual":
        return VIRTUAL_PERCEPTION, VIRTUAL_ACTUATION
    raise ValueError(f"unknown platform {platform!r}")
