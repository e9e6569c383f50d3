"""The shootout challenge's game: a person against a learned robot, two robots on one field.

The simulator has had a second controllable robot all along (:class:`~backend.sim.aibo.
AiboSoccer`: ``Start.other_*``, :meth:`~backend.sim.aibo.AiboSoccer.set_other_action`,
:meth:`~backend.sim.aibo.AiboSoccer.other_perception`); the goalie task drives it with the
scripted shooter. Here it is driven by an *opponent policy*: the crowd policy of a scope,
playing the role it learned. A crowd goalie (learned in the goalie task) keeps goal while
the person shoots; a crowd scorer (learned in a score task) shoots while the person keeps
goal. "Our" robot (the platform's perception and action, the live session's) is the
person's.

Shots. A :class:`ShootoutPlan` is ``len(locations)`` shots, one per field-test start
location (1-based, drawn without repeats from the seed by :meth:`ShootoutPlan.draw`); shot
``k`` at location ``L`` is seeded :func:`~backend.sim.task.trial_seed(seed, L, k)
<backend.sim.task.trial_seed>`. Its start (:func:`shootout_start`) is the research
shootout's (``research/shootout.py``, thesis §5.4.2): the scorer and the ball where the
score field test puts them, the goalie centred in its goal facing the field where the
goalie field test puts it; whoever is the person. A shot ends on a goal (the scorer's
point) or when its ``shot_seconds`` run out (the goalie's point: a save), as in the
research shootout. The noise is the field test's (:data:`~backend.sim.task.
FIELD_TEST_CONFIG`) for both robots.

Perception. The second robot sees from its own camera, with our robot as the occluder,
egocentric like ours (the research shootout checks that a goalie trained as our robot sees
the same from the same spot as the second robot): the crowd policy needs no mirroring. The
second robot's perception is noise-free.

:class:`ShootoutSoccer` is the platform (the opponent acts before every step, the goal is
watched); :class:`ShootoutScore` tallies the shots; :func:`play_shootout` plays a whole
shootout headless (a scripted person, tests and benches). All plain synchronous objects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from backend.sim import field as fld
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.platform import TICK_HZ
from backend.sim.task import (
    FIELD_TEST_CONFIG,
    GOALIE_X,
    choose_locations,
    location,
    n_locations,
    trial_seed,
)

HUMAN_ROLES = ("scorer", "goalie")
"""What the person plays; the robot plays the other one."""
SHOTS_RANGE = (1, 13)
"""Shots per shootout: at least one, at most one per start location."""
DEFAULT_SHOTS = 5
SHOT_SECONDS_RANGE = (5.0, 60.0)
DEFAULT_SHOT_SECONDS = 30.0
"""A shot's time limit (the research shootout's 900 ticks at 30 Hz)."""


class Policy(Protocol):
    """Anything that maps a 24-D perception to a 10-D actuation (``reset`` optional)."""

    def act(self, perception: np.ndarray) -> np.ndarray: ...


def crowd_role(human_role: str) -> str:
    """The robot's role against a person playing ``human_role``."""
    if human_role not in HUMAN_ROLES:
        raise ValueError(f"human_role must be one of {HUMAN_ROLES}, got {human_role!r}")
    return "goalie" if human_role == "scorer" else "scorer"


def role_of_game(game: str) -> str:
    """The role a policy learned in game ``game`` plays (``"goalie"`` keeps, ``"score"``
    shoots)."""
    if game not in ("score", "goalie"):
        raise ValueError(f"game must be 'score' or 'goalie', got {game!r}")
    return "goalie" if game == "goalie" else "scorer"


def shootout_start(loc: int, human_role: str) -> fld.Start:
    """The start of a shot from 1-based location ``loc``: the scorer and the ball as in the
    score field test, the goalie in its goal facing the field as in the goalie field test;
    our robot is the person's (``human_role``), the second robot the crowd policy's."""
    s = location(loc).start
    scorer = (s.robot_x, s.robot_y, s.robot_heading)
    goalie = (GOALIE_X, 0.0, math.pi)
    ours, theirs = (scorer, goalie) if human_role == "scorer" else (goalie, scorer)
    return fld.Start(
        robot_x=ours[0],
        robot_y=ours[1],
        robot_heading=ours[2],
        ball_x=s.ball_x,
        ball_y=s.ball_y,
        other_x=theirs[0],
        other_y=theirs[1],
        other_heading=theirs[2],
        other_role=crowd_role(human_role),
    )


@dataclass(frozen=True, slots=True)
class ShootoutPlan:
    """A shootout's shots: who the person plays, the 1-based location of each shot, the
    seed, and a shot's time limit (module docstring)."""

    human_role: str
    locations: tuple[int, ...]
    seed: int
    shot_seconds: float = DEFAULT_SHOT_SECONDS

    def __post_init__(self) -> None:
        crowd_role(self.human_role)  # ValueError for an unknown role
        lo, hi = SHOTS_RANGE
        if not lo <= len(self.locations) <= hi:
            raise ValueError(f"a shootout has {lo}..{hi} shots, got {len(self.locations)}")
        choose_locations(list(self.locations))  # ValueError for an unknown location
        if len(set(self.locations)) != len(self.locations):
            raise ValueError("a shootout shoots once from each of its locations")
        lo_s, hi_s = SHOT_SECONDS_RANGE
        if not lo_s <= self.shot_seconds <= hi_s:  # also refuses NaN
            raise ValueError(f"shot_seconds must be in [{lo_s:g}, {hi_s:g}]")

    @classmethod
    def draw(
        cls,
        human_role: str,
        shots: int = DEFAULT_SHOTS,
        seed: int = 0,
        shot_seconds: float = DEFAULT_SHOT_SECONDS,
    ) -> ShootoutPlan:
        """``shots`` distinct locations drawn from ``seed`` (the same seed, the same
        shots), in the order drawn."""
        lo, hi = SHOTS_RANGE
        if not lo <= shots <= min(hi, n_locations()):
            raise ValueError(f"a shootout has {lo}..{hi} shots, got {shots}")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5407]))
        picked = rng.choice(np.arange(1, n_locations() + 1), size=shots, replace=False)
        return cls(human_role, tuple(int(i) for i in picked), int(seed), float(shot_seconds))

    @property
    def shots(self) -> int:
        return len(self.locations)

    @property
    def crowd_role(self) -> str:
        return crowd_role(self.human_role)

    @property
    def shot_ticks(self) -> int:
        return max(1, round(self.shot_seconds * TICK_HZ))

    def shot_seed(self, k: int) -> int:
        """The simulator seed of shot ``k`` (0-based)."""
        return trial_seed(self.seed, self.locations[k], k)

    def start(self, k: int) -> fld.Start:
        """The start of shot ``k`` (0-based)."""
        return shootout_start(self.locations[k], self.human_role)

    def to_dict(self) -> dict[str, Any]:
        return {
            "human_role": self.human_role,
            "locations": list(self.locations),
            "seed": self.seed,
            "shot_seconds": self.shot_seconds,
        }


@dataclass(frozen=True, slots=True)
class ShotOutcome:
    """One shot: where from, its seed, whether it went in, how many ticks it took."""

    location: int
    seed: int
    goal: bool
    ticks: int

    def to_dict(self) -> dict[str, Any]:
        return {"location": self.location, "seed": self.seed, "goal": self.goal,
                "ticks": self.ticks}  # fmt: skip


@dataclass
class ShootoutScore:
    """The shots played so far and the points: the scorer's goals against the goalie's
    saves, counted for the person and for the robot."""

    plan: ShootoutPlan
    outcomes: list[ShotOutcome] = field(default_factory=list)

    def record(self, goal: bool, ticks: int) -> ShotOutcome:
        """Count the next shot (``ValueError`` once every shot is played)."""
        k = len(self.outcomes)
        if k >= self.plan.shots:
            raise ValueError("every shot of this shootout has been played")
        out = ShotOutcome(self.plan.locations[k], self.plan.shot_seed(k), bool(goal), int(ticks))
        self.outcomes.append(out)
        return out

    @property
    def played(self) -> int:
        return len(self.outcomes)

    @property
    def over(self) -> bool:
        return self.played >= self.plan.shots

    @property
    def goals(self) -> int:
        return sum(o.goal for o in self.outcomes)

    @property
    def saves(self) -> int:
        return self.played - self.goals

    @property
    def human_points(self) -> int:
        """Goals if the person shoots, saves if they keep goal."""
        return self.goals if self.plan.human_role == "scorer" else self.saves

    @property
    def robot_points(self) -> int:
        return self.played - self.human_points

    @property
    def winner(self) -> str | None:
        """``human``, ``robot`` or ``draw`` once every shot is played, else None."""
        if not self.over:
            return None
        if self.human_points == self.robot_points:
            return "draw"
        return "human" if self.human_points > self.robot_points else "robot"

    def to_dict(self) -> dict[str, Any]:
        return {
            "played": self.played,
            "goals": self.goals,
            "saves": self.saves,
            "human_points": self.human_points,
            "robot_points": self.robot_points,
            "winner": self.winner,
            "shots": [o.to_dict() for o in self.outcomes],
        }


class ShootoutSoccer(AiboSoccer):
    """The AIBO simulator with the opponent policy driving the second robot.

    On every :meth:`step` the opponent acts on :meth:`other_perception` (what it sees at
    the same instant as our robot's perception the caller acted on), then the world steps
    once; :attr:`goal` turns true on the shot's first goal and stays so until the next
    :meth:`reset`, and :attr:`shot_goal_tick` is the tick it went in. Every shot's start has
    the second robot (:func:`shootout_start`); stepping without one raises. The opponent is a pure
    function of its perception (a learned policy), so a snapshot carries only the goal.
    """

    def __init__(self, opponent: Policy, config: AiboConfig | None = None) -> None:
        # Set before AiboSoccer.__init__, which resets (and so calls our reset).
        self.opponent = opponent
        self.goal = False
        self.shot_goal_tick: int | None = None
        super().__init__(config if config is not None else FIELD_TEST_CONFIG)

    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        p = super().reset(seed=seed, start=start)
        reset = getattr(self.opponent, "reset", None)
        if callable(reset):
            reset()
        self.goal, self.shot_goal_tick = False, None
        return p

    def step(self, action: np.ndarray) -> np.ndarray:
        self.actuation_space.check(action)  # a bad action changes nothing, the opponent too
        self.set_other_action(np.asarray(self.opponent.act(self.other_perception()), float))
        p = super().step(action)
        if "goal" in self.events and not self.goal:
            self.goal, self.shot_goal_tick = True, self.tick
        return p

    def snapshot(self) -> dict[str, Any]:
        d = super().snapshot()
        d["shootout"] = {"goal": self.goal, "goal_tick": self.shot_goal_tick}
        return d

    def restore(self, state: dict[str, Any]) -> None:
        super().restore(state)
        s = state.get("shootout") or {}
        self.goal, self.shot_goal_tick = bool(s.get("goal", False)), s.get("goal_tick")

    def copy(self) -> ShootoutSoccer:
        new = ShootoutSoccer(self.opponent, self.config)
        new.restore(self.snapshot())
        return new


def play_shot(
    plan: ShootoutPlan, k: int, human: Policy, opponent: Policy, config: AiboConfig | None = None
) -> ShotOutcome:
    """Shot ``k`` of ``plan`` headless: ``human`` drives our robot, ``opponent`` the
    second; returns its outcome (not yet counted anywhere)."""
    env = ShootoutSoccer(opponent, config)
    p = env.reset(seed=plan.shot_seed(k), start=plan.start(k))
    reset = getattr(human, "reset", None)
    if callable(reset):
        reset()
    ticks = plan.shot_ticks
    for t in range(1, ticks + 1):
        p = env.step(np.asarray(human.act(p), dtype=float))
        if env.goal:
            ticks = t
            break
    return ShotOutcome(plan.locations[k], plan.shot_seed(k), env.goal, ticks)


def play_shootout(
    plan: ShootoutPlan, human: Policy, opponent: Policy, config: AiboConfig | None = None
) -> ShootoutScore:
    """Every shot of ``plan`` headless (:func:`play_shot`), counted."""
    score = ShootoutScore(plan)
    for k in range(plan.shots):
        o = play_shot(plan, k, human, opponent, config)
        score.record(o.goal, o.ticks)
    return score
