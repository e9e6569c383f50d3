"""The soccer tasks, defined once: what live sessions play, the field test scores, the bots
drive, the study trains and the page names.

A :class:`Task` (``ugs``, ``mgs``, ``goalie``; :data:`TASKS`, :func:`get_task`) owns its
name, title and description; its hand-coded controller (thesis ch. 5); the *game* it is
played in (``"score"``: put the ball in the goal; ``"goalie"``: keep a shot out); the
simulator's noise for that game (:data:`FIELD_TEST_CONFIG`, :data:`GOALIE_TEST_CONFIG`); its
start locations; the trial length (2.5 minutes, thesis §5); the referee that decides a
trial (:class:`Referee`); the goalie's shot set-up (the scripted
:class:`~backend.sim.controllers.shooter.Shooter` behind the ball, facing the goal centre);
and the trials per location of the thesis' Table 5.1 (3 for the scorers, 5 for the goalie).

:meth:`Task.make_platform` builds the game (:class:`TaskSoccer`: the AIBO simulator that
drives the shooter and runs the referee on every step), so a live goalie session and a
goalie field-test trial from the same location under the same seed start identically and
see the same shots.

Start locations
---------------
The 13 locations of ``backend/sim/data/start_locations.json`` (thesis Figure 5.3) are
numbered **1 … 13** everywhere outside the simulator: in :meth:`Task.start`, the field test
and its seeds, the REST ``start`` field of a new session, the websocket ``episode_start``
message, episode rows (``Episode.start["start_location"]``), the bots and the page. Only
:meth:`AiboSoccer.reset(start=i) <backend.sim.aibo.AiboSoccer.reset>` takes a list
position (0-based); nothing outside ``backend/sim/aibo.py`` passes it an int — callers pass
the :class:`~backend.sim.field.Start` that :meth:`Task.start` gives.

Seeds
-----
A trial's randomness (placement noise, sensing, gait and kick noise) all comes from the
simulator's seed. The field test derives trial ``k`` at location ``L`` from its seed ``s``
by :func:`trial_seed(s, L, k) <trial_seed>`; a live episode uses the seed its
``episode_start`` message names (else the session's seed plus the episode number), so the
live episode seeded ``trial_seed(s, L, k)`` at location ``L`` *is* that trial.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from backend.sim import field as fld
from backend.sim.aibo import BODY_LENGTH, AiboConfig, AiboSoccer
from backend.sim.controllers import Controller, make_controller
from backend.sim.platform import TICK_HZ

GAMES = ("score", "goalie")
TRIAL_SECONDS = 150.0  # thesis §5: trials of at most 2.5 minutes
TRIAL_TICKS = round(TRIAL_SECONDS * TICK_HZ)  # 4500 at 30 Hz
GOALIE_X = fld.GOAL_LINE_X - 0.25  # goalie's start: centred, just in front of the goal
SHOT_MAX_Y = 1.4  # m: goalie-trial balls nearer a side wall are moved in to this
SHOOTER_GAP = 0.30  # m between shooter and ball centres at the start
REST_SPEED = 0.03  # m/s: below this the ball counts as at rest
REST_TICKS = 15  # a shot is held out once the ball has rested this long without a goal

# The field test's noise: placement noise as in the thesis, plus a little sensing, gait and
# kick noise so that repeated trials from one location differ as on a real robot.
FIELD_TEST_CONFIG = AiboConfig(
    placement_noise=0.10,
    heading_noise=math.radians(10),
    perception_noise=0.02,
    miss_rate=0.05,
    motor_noise=0.01,
    walk_noise=0.15,
    kick_noise=math.radians(8),
)
# Goalie trials: the thesis' shots were kicked by a skilled person "towards the center of the
# goal"; the scripted shooter's kick is given a steadier aim so that few shots miss anyway.
GOALIE_TEST_CONFIG = replace(FIELD_TEST_CONFIG, kick_noise=math.radians(3))


# -- start locations ----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Location:
    """One start location: its 1-based index, name and scorer start."""

    index: int
    name: str
    start: fld.Start


def load_locations(path: Path | None = None) -> list[Location]:
    """The start locations of a locations file (default: the 13 of the field test), in file
    order, numbered 1 … n unless the file gives an ``index``."""
    p = path or fld.START_LOCATIONS_PATH
    data = json.loads(Path(p).read_text())
    rows = data["locations"] if isinstance(data, dict) else data
    starts = fld.load_start_locations(p)
    return [
        Location(int(r.get("index", i + 1)), str(r.get("name", f"location {i + 1}")), s)
        for i, (r, s) in enumerate(zip(rows, starts, strict=True))
    ]


@functools.cache
def locations() -> tuple[Location, ...]:
    """The 13 field-test locations (read once), ``locations()[i - 1].index == i``."""
    locs = tuple(load_locations())
    if [loc.index for loc in locs] != list(range(1, len(locs) + 1)):
        raise ValueError("start_locations.json must number its locations 1, 2, … in order")
    return locs


def n_locations() -> int:
    """How many start locations there are (13)."""
    return len(locations())


def location(index: int) -> Location:
    """Start location ``index`` (1-based); ``ValueError`` names the valid range."""
    n = n_locations()
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 1 <= index <= n:
        raise ValueError(f"start location must be 1..{n}, got {index!r}")
    return locations()[int(index) - 1]


def choose_locations(chosen: list[int] | tuple[int, ...] | None = None) -> list[Location]:
    """The locations with these 1-based indices, in the order given (default: all 13).
    ``ValueError`` for an unknown index or an empty choice."""
    n = n_locations()
    picked = list(range(1, n + 1)) if chosen is None else list(chosen)
    unknown = [i for i in picked if isinstance(i, bool) or not 1 <= i <= n]
    if unknown or not picked:
        raise ValueError(f"unknown locations {unknown}; known 1..{n}")
    return [location(i) for i in picked]


def trial_seed(seed: int, location: int, trial: int) -> int:
    """Independent, order-free seed of trial ``trial`` at 1-based ``location``."""
    return int(np.random.SeedSequence([seed, location, trial]).generate_state(1)[0])


def shot_start(loc: Location) -> fld.Start:
    """The goalie's trial at ``loc``: goalie centred in its goal facing the field, the ball at
    the location and the shooter behind it facing the goal centre.

    Balls close to a side wall are moved in to ``SHOT_MAX_Y`` so that the shooter fits
    behind them (the thesis' kicker was a person, who fits anywhere).
    """
    bx = loc.start.ball_x
    by = max(-SHOT_MAX_Y, min(SHOT_MAX_Y, loc.start.ball_y))
    dx, dy = fld.GOAL_LINE_X - bx, -by
    n = math.hypot(dx, dy)
    ux, uy = dx / n, dy / n
    back = SHOOTER_GAP + BODY_LENGTH / 2
    return fld.Start(
        robot_x=GOALIE_X,
        robot_y=0.0,
        robot_heading=math.pi,
        ball_x=bx,
        ball_y=by,
        other_x=bx - back * ux,
        other_y=by - back * uy,
        other_heading=math.atan2(uy, ux),
        other_role="shooter",
    )


# -- deciding a trial -----------------------------------------------------------------------
class Referee:
    """Decides one trial of a game from the simulator's events and true ball speed.

    ``"score"``: a goal is a success (``"goal"``); otherwise the trial times out
    (``"timeout"``). ``"goalie"``: a goal is a failure (``"conceded"``); once the shot is
    kicked, the ball resting ``REST_TICKS`` ticks without a goal is a success (``"saved"``);
    a trial that times out after the shot is ``"saved"`` too, one with no shot is not a
    success (``"no_shot"``). The first decision stands (:attr:`outcome`); the field test
    stops there, a live episode plays on.
    """

    def __init__(self, game: str) -> None:
        if game not in GAMES:
            raise ValueError(f"game must be one of {GAMES}, got {game!r}")
        self.game = game
        self.outcome: str | None = None
        self.success: bool | None = None
        self.decided_tick: int | None = None
        self.shot_tick: int | None = None
        self.rest = 0

    def observe(self, tick: int, events: list[str], ball_speed: float) -> str | None:
        """Take one tick's events; returns the outcome once decided (else None)."""
        if self.outcome is not None:
            return self.outcome
        if "goal" in events:
            scored = self.game == "score"
            return self._decide(tick, scored, "goal" if scored else "conceded")
        if self.game == "score":
            return None
        if self.shot_tick is None:
            if "other_kick_hit" in events:
                self.shot_tick = tick
            return None
        self.rest = self.rest + 1 if ball_speed < REST_SPEED else 0
        if self.rest >= REST_TICKS:
            return self._decide(tick, True, "saved")
        return None

    def _decide(self, tick: int, success: bool, outcome: str) -> str:
        self.success, self.outcome, self.decided_tick = success, outcome, tick
        return outcome

    def verdict(self) -> tuple[bool, str]:
        """(success, outcome): the decision if there is one, else the verdict of a trial
        that ends now (time up or ended by the player)."""
        if self.outcome is not None:
            assert self.success is not None
            return self.success, self.outcome
        if self.game == "score":
            return False, "timeout"
        return (True, "saved") if self.shot_tick is not None else (False, "no_shot")

    def state(self) -> dict[str, Any]:
        return {
            "game": self.game,
            "outcome": self.outcome,
            "success": self.success,
            "decided_tick": self.decided_tick,
            "shot_tick": self.shot_tick,
            "rest": self.rest,
        }

    @classmethod
    def from_state(cls, d: dict[str, Any]) -> Referee:
        r = cls(str(d["game"]))
        r.outcome, r.success, r.decided_tick = d["outcome"], d["success"], d["decided_tick"]
        r.shot_tick, r.rest = d["shot_tick"], int(d["rest"])
        return r


def _controller_state(c: Controller) -> dict[str, Any]:
    # The scripted opponents' memory is their FSM state (and their sub-controllers').
    out: dict[str, Any] = {}
    for k, v in vars(c).items():
        if isinstance(v, Controller):
            out[k] = _controller_state(v)
        elif v is None or isinstance(v, str | int | float | bool):
            out[k] = v
    return out


def _load_controller_state(c: Controller, d: dict[str, Any]) -> None:
    for k, v in d.items():
        cur = vars(c).get(k)
        if isinstance(cur, Controller) and isinstance(v, dict):
            _load_controller_state(cur, v)
        elif k in vars(c):
            setattr(c, k, v)


# -- the game -------------------------------------------------------------------------------
class TaskSoccer(AiboSoccer):
    """The AIBO soccer simulator playing one task's game.

    On every :meth:`step` the task's scripted opponent (the goalie task's shooter, when the
    start has a second robot in the ``"shooter"`` role) acts on what it sees before the
    world moves, and :attr:`referee` judges the tick. A snapshot carries the opponent's and
    the referee's state, so :meth:`restore` and :meth:`copy` continue the same game.
    """

    def __init__(self, task: Task, config: AiboConfig | None = None) -> None:
        # Set before AiboSoccer.__init__, which resets (and so calls our reset).
        self.task = task
        self.referee = Referee(task.game)
        self.opponent: Controller | None = None
        super().__init__(config if config is not None else task.config)

    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        p = super().reset(seed=seed, start=start)
        self.referee = Referee(self.task.game)
        shooter = self.other is not None and self.start.other_role == "shooter"
        self.opponent = self.task.make_opponent() if shooter else None
        return p

    def step(self, action: np.ndarray) -> np.ndarray:
        self.actuation_space.check(action)  # a bad action changes nothing, the opponent too
        if self.opponent is not None:
            self.set_other_action(self.opponent.act(self.other_perception()))
        p = super().step(action)
        v = self.world.ball.velocity
        self.referee.observe(self.tick, self.events, math.hypot(v.x, v.y))
        return p

    def snapshot(self) -> dict[str, Any]:
        d = super().snapshot()
        d["task"] = {
            "name": self.task.name,
            "opponent": None if self.opponent is None else _controller_state(self.opponent),
            "referee": self.referee.state(),
        }
        return d

    def restore(self, state: dict[str, Any]) -> None:
        t = state.get("task")
        referee = Referee.from_state(t["referee"]) if t else Referee(self.task.game)
        opponent = None
        if t and t["opponent"] is not None:
            opponent = self.task.make_opponent()
            if opponent is not None:
                _load_controller_state(opponent, t["opponent"])
        super().restore(state)
        self.referee, self.opponent = referee, opponent

    def copy(self) -> TaskSoccer:
        new = TaskSoccer(self.task, self.config)
        new.restore(self.snapshot())
        return new


# -- tasks ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Task:
    """One soccer task.

    Attributes
    ----------
    name, title, description
        Short id (``ugs``), the label people see, one sentence on what to do.
    game
        ``"score"`` or ``"goalie"``: the starts, the opponent and the referee.
    controller
        The hand-coded controller (:func:`backend.sim.controllers.make_controller` name):
        the HCC/HGC demonstrator of a live session and the field test's baseline.
    trials_per_location
        Trials per location in the thesis' field test (Table 5.1).
    trial_seconds
        Length of a trial (a live episode's clock, the field test's time limit).
    config
        The simulator's noise in this game (live sessions and the field test alike).
    opponent
        The scripted second robot's controller, or None (no second robot).
    """

    name: str
    title: str
    description: str
    game: str
    controller: str
    trials_per_location: int
    config: AiboConfig
    trial_seconds: float = TRIAL_SECONDS
    opponent: str | None = None

    @property
    def trial_ticks(self) -> int:
        """The trial length in ticks (4500)."""
        return round(self.trial_seconds * TICK_HZ)

    @property
    def n_locations(self) -> int:
        return n_locations()

    def make_controller(self) -> Controller:
        """A fresh hand-coded controller for this task."""
        return make_controller(self.controller)

    def make_opponent(self) -> Controller | None:
        """A fresh scripted opponent (the goalie's shooter), or None."""
        return None if self.opponent is None else make_controller(self.opponent)

    def make_platform(self, config: AiboConfig | None = None) -> TaskSoccer:
        """The simulator playing this task (``config`` overrides the task's noise)."""
        return TaskSoccer(self, config)

    def referee(self) -> Referee:
        """A fresh referee for one trial."""
        return Referee(self.game)

    def start(self, loc: int | Location) -> fld.Start:
        """The start of a trial at 1-based location ``loc`` (or a :class:`Location`): the
        scorer's pose and ball, or for the goalie the shot set-up (:func:`shot_start`)."""
        where = loc if isinstance(loc, Location) else location(loc)
        return shot_start(where) if self.game == "goalie" else where.start

    def episode_location(self, episode: int, requested: int | None) -> int | None:
        """The 1-based location episode ``episode`` of a live session starts from: the one
        requested, else for the goalie locations 1, 2, … 13, 1, … in turn (every goalie
        episode is a shot from a location), else None (the scorer's kick-off)."""
        if requested is not None:
            location(requested)  # ValueError for a bad index
            return int(requested)
        if self.game == "goalie":
            return episode % n_locations() + 1
        return None

    def episode_start(self, episode: int, requested: int | None) -> fld.Start:
        """The :class:`~backend.sim.field.Start` of a live episode (see
        :meth:`episode_location`; the kick-off is ``Start()``: robot at (-0.5, 0) facing the
        goal, ball on the centre spot)."""
        loc = self.episode_location(episode, requested)
        return fld.Start() if loc is None else self.start(loc)


UGS = Task(
    "ugs",
    "Unimap goal scorer",
    "Score a goal: find the ball, take it to the goal and kick.",
    "score",
    "ugs",
    3,
    FIELD_TEST_CONFIG,
)
MGS = Task(
    "mgs",
    "Multimap goal scorer",
    "Score a goal: find the ball, trap it, turn with it to the goal and kick.",
    "score",
    "mgs",
    3,
    FIELD_TEST_CONFIG,
)
GOALIE = Task(
    "goalie",
    "Goalie",
    "Keep the shooter's shot out of the goal: block it or clear it.",
    "goalie",
    "goalie",
    5,
    GOALIE_TEST_CONFIG,
    opponent="shooter",
)
TASKS: dict[str, Task] = {t.name: t for t in (UGS, MGS, GOALIE)}
"""The tasks by name, in the order of the thesis' Table 5.1."""


def get_task(name: str) -> Task:
    """The task ``name`` (``ugs``, ``mgs`` or ``goalie``); ``ValueError`` lists the known."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; known: {list(TASKS)}") from None


def game_task(game: str | Task) -> Task:
    """The task to play game ``game`` by: a Task as is, a task name, or a game name
    (``"score"``: the scorers' game, as UGS and MGS share it; ``"goalie"``)."""
    if isinstance(game, Task):
        return game
    if game in TASKS:
        return TASKS[game]
    for t in TASKS.values():
        if t.game == game:
            return t
    raise ValueError(f"task must be one of {[*GAMES, *TASKS]}, got {game!r}")
