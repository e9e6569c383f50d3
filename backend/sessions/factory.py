"""What a play session is made of, and how its parts are built from a request.

A :class:`SessionSpec` names the platform (``aibo`` or ``virtual``), the task (a
:class:`backend.sim.task.Task`: ``ugs``, ``mgs``, ``goalie``; its game is the simulator the
session plays, its hand-coded controller drives the HGC/HCC demonstrators, its start
locations and shot set-up start the episodes), the demonstrator kind, the learner kind and
hyper-parameters, whether it learns at all, τ, learn-from-default, the seed and the default
start location (1-based, as everywhere). A shootout challenge's session also carries its
:class:`ShootoutSetup` (the plan and the crowd policy it plays against): its platform is a
:class:`~backend.sim.shootout.ShootoutSoccer` with that policy driving the second robot,
and its episodes are the plan's shots.
:func:`build_loop` turns it into a ready :class:`~backend.loop.DoggedLoop` (reset to the
first episode); :func:`episode_start` gives the start configuration of each episode,
:func:`episode_location` the location it started from and :func:`episode_verdict` the
task's verdict on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from backend.learners.base import Learner
from backend.learners.registry import learner_class, live_config
from backend.loop import (
    ControllerDemonstrator,
    Demonstrator,
    DoggedLoop,
    HelpedHuman,
    HumanDemonstrator,
    HumanGatedController,
    NullDemonstrator,
)
from backend.loop.policy import LearnedPolicy
from backend.sessions.consolidation import ConsolidationSlots
from backend.sessions.learner_process import ProcessLearner
from backend.sessions.snapshot import learner_from_bytes
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.field import Start
from backend.sim.platform import Platform
from backend.sim.shootout import ShootoutPlan, ShootoutSoccer
from backend.sim.spaces import Space
from backend.sim.task import TASKS, TRIAL_SECONDS, TaskSoccer, get_task, location
from backend.sim.virtual import VIRTUAL_ACTUATION, VIRTUAL_PERCEPTION, VirtualPlatform

PLATFORMS = ("aibo", "virtual")
DEMONSTRATORS = ("human", "hgc", "hcc", "none")
# The thesis' trials last 2.5 minutes (the tasks' trial length); the server's clock ends
# each one (LiveSession).
DEFAULT_TRIAL_SECONDS = TRIAL_SECONDS
TRIAL_SECONDS_RANGE = (1.0, 3600.0)


@dataclass(frozen=True)
class ShootoutSetup:
    """A shootout challenge: its shots, and the saved learner (``snapshot()`` bytes) of
    the crowd policy that drives the second robot."""

    plan: ShootoutPlan
    opponent: bytes = field(repr=False)

    @property
    def task(self) -> str:
        """The session's task: the person's game (a scorer plays UGS's, a goalie the
        goalie's)."""
        return "ugs" if self.plan.human_role == "scorer" else "goalie"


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
    # On: the session is one trial. At its time up it closes episode 0 and stops ticking
    # (live until ended) instead of starting the next episode, so nothing is logged or
    # learned after the trial (a study's trial).
    stop_at_time_up: bool = False
    # Off: the learner is never saved as a policy when the session ends (idle, shut down,
    # failed, a trial over), whoever asks: a study that keeps no trial learners.
    keep_learner: bool = True
    shootout: ShootoutSetup | None = None

    def check(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.platform not in PLATFORMS:
            raise ValueError(f"platform must be one of {PLATFORMS}, got {self.platform!r}")
        if self.platform == "aibo" and self.task not in TASKS:
            raise ValueError(f"task must be one of {list(TASKS)} on aibo, got {self.task!r}")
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
            if self.platform != "aibo":
                raise ValueError(f"the {self.platform} platform has no start locations")
            location(self.start)  # ValueError: "start location must be 1..13"
        live_config(self.learner_kind, self.learner_params)  # bounds: learners/registry.py
        if self.shootout is not None:
            so = self.shootout
            if (self.platform, self.task, self.demonstrator) != ("aibo", so.task, "human"):
                raise ValueError(f"a shootout is played on aibo/{so.task} by a human")
            if self.start is not None or self.learning:
                raise ValueError("a shootout's shots are its plan's, and nothing is learned")
            if self.trial_seconds != so.plan.shot_seconds:
                raise ValueError("a shootout's trial is its shot")
            if self.stop_at_time_up:
                raise ValueError("a shootout ends after its last shot, not at a time up")


def build_platform(spec: SessionSpec) -> Platform:
    """The session's simulator: its task's game on aibo (:class:`TaskSoccer`), or the
    shootout against the crowd policy (:class:`ShootoutSoccer`)."""
    if spec.shootout is not None:
        opponent = learner_from_bytes(spec.shootout.opponent)
        return ShootoutSoccer(LearnedPolicy(opponent, name="crowd"))
    if spec.platform == "aibo":
        assert spec.task is not None
        return get_task(spec.task).make_platform()
    return VirtualPlatform()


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
        hgc = HumanGatedController(get_task(spec.task).make_controller())
        human = HumanDemonstrator(platform.actuation_space, max_age=spec.hold_max_age)
        return HelpedHuman(human, hgc), human, hgc
    if spec.demonstrator == "hcc":
        assert spec.task is not None
        return ControllerDemonstrator(get_task(spec.task).make_controller()), None, None
    return NullDemonstrator(), None, None


def episode_location(spec: SessionSpec, episode: int, start: int | None) -> int | None:
    """The 1-based start location episode ``episode`` starts from (``start``, else the
    session's default, else the task's choice: :meth:`Task.episode_location`); None for
    the scorer's kick-off and on platforms without locations. ``ValueError`` for a start
    the platform lacks."""
    if spec.platform != "aibo":
        if start is not None:
            raise ValueError(f"the {spec.platform} platform has no start locations")
        return None
    if spec.shootout is not None:
        if start is not None:
            raise ValueError("a shootout's shots start where its plan says")
        plan = spec.shootout.plan
        return plan.locations[min(episode, plan.shots - 1)]
    assert spec.task is not None
    return get_task(spec.task).episode_location(episode, spec.start if start is None else start)


def episode_start(spec: SessionSpec, episode: int, start: int | None, seed: int) -> Start | None:
    """Start configuration for ``platform.reset``: the task's start at
    :func:`episode_location` (the goalie's shot set-up, exactly as in the field test; the
    scorer's kick-off when there is no location); None on the virtual platform. ``seed``
    is the episode's platform seed: it places nothing here (the platform's reset draws the
    placement noise from it), so episode ``n`` seeded ``trial_seed(s, L, k)`` at location
    ``L`` is the field test's trial ``k`` at ``L`` under seed ``s``."""
    del seed  # kept in the signature: callers pass the episode's seed with its start
    loc = episode_location(spec, episode, start)
    if spec.platform != "aibo":
        return None
    if spec.shootout is not None:
        plan = spec.shootout.plan
        return plan.start(min(episode, plan.shots - 1))
    assert spec.task is not None
    return get_task(spec.task).episode_start(episode, loc)


def episode_verdict(spec: SessionSpec, platform: Platform) -> bool | None:
    """The task's verdict on the episode ``platform`` is playing (its referee's: a goal for
    the scorers, a shot held out for the goalie; in a shootout the person's: a goal when
    they shoot, a save when they keep goal), or None where no task judges it."""
    if isinstance(platform, ShootoutSoccer) and spec.shootout is not None:
        return platform.goal == (spec.shootout.plan.human_role == "scorer")
    if isinstance(platform, TaskSoccer):
        return platform.referee.verdict()[0]
    return None


def build_loop(
    spec: SessionSpec,
    snapshot: bytes | None = None,
    *,
    own_process: bool = False,
    consolidation: ConsolidationSlots | None = None,
) -> tuple[DoggedLoop, HumanDemonstrator | None, HumanGatedController | None]:
    """A loop for ``spec`` (learner from ``snapshot`` if given), reset to episode 0;
    with ``own_process`` the learner runs in a worker process (:class:`ProcessLearner`),
    which consolidates in the background as ``consolidation`` says."""
    spec.check()
    platform = build_platform(spec)
    learner: Any = build_learner(spec, platform, snapshot)
    if own_process:
        learner = ProcessLearner(learner, consolidation)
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
