"""The standard field test of thesis §5 (Figure 5.3, Table 5.1): 13 start locations.

Each location (``backend/sim/data/start_locations.json``) places the ball and the robot
somewhere on the field; every trial adds placement noise and runs for at most
``TRIAL_TICKS`` = 2.5 simulated minutes (4500 ticks at 30 Hz), ending early on success.

Tasks
-----
``"score"``
    The controller drives the robot from the location's pose; success is a goal.
``"goalie"``
    The controller is the goalie, started centred in front of the goal facing the field;
    the ball is at the location and the scripted :class:`~backend.sim.controllers.shooter.
    Shooter` (the second robot, placed behind the ball facing the goal centre) dribbles it
    into range and shoots once. Success is the shot blocked or cleared: the ball comes to
    rest, or the trial ends, without a goal. A trial in which the shooter never shoots is
    not a success (``outcome == "no_shot"``).

Seeds are derived from ``(seed, location, trial)``, so a field test is reproducible and its
trials independent of the order they run in. The referee (goal, shot, ball at rest) reads
the simulator's true state; the controllers never do — they get the perception only.

``python -m backend.sim.field_test --render-starts docs/img`` draws the 13 locations.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from backend.sim import field as fld
from backend.sim.aibo import BODY_LENGTH, AiboConfig, AiboSoccer
from backend.sim.controllers.shooter import Shooter

TRIAL_TICKS = 4500  # 2.5 min at 30 Hz (thesis §5)
TASKS = ("score", "goalie")
GOALIE_X = fld.GOAL_LINE_X - 0.25  # goalie's start: centred, just in front of the goal
SHOT_MAX_Y = 1.4  # m: goalie-trial balls nearer a side wall are moved in to this
SHOOTER_GAP = 0.30  # m between shooter and ball centres at the start
REST_SPEED = 0.03  # m/s: below this the ball counts as at rest
REST_TICKS = 15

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


class Policy(Protocol):
    """Anything that maps a 24-D perception to a 10-D actuation (a controller, a learner
    adapter); ``reset`` is called before each trial if present."""

    def act(self, perception: np.ndarray) -> np.ndarray: ...


Recorder = Callable[[np.ndarray, np.ndarray, Any], None]
Progress = Callable[[int, int], None]


@dataclass(frozen=True, slots=True)
class Location:
    """One field-test location: its 1-based index, name and scorer start."""

    index: int
    name: str
    start: fld.Start


def load_locations(path: Path | None = None) -> list[Location]:
    """The 13 field-test locations, in file order (index 1 … 13)."""
    p = path or fld.START_LOCATIONS_PATH
    data = json.loads(Path(p).read_text())
    rows = data["locations"] if isinstance(data, dict) else data
    starts = fld.load_start_locations(p)
    return [
        Location(int(r.get("index", i + 1)), str(r.get("name", f"location {i + 1}")), s)
        for i, (r, s) in enumerate(zip(rows, starts, strict=True))
    ]


def choose_locations(locations: Sequence[int] | None = None) -> list[Location]:
    """The field-test locations with these 1-based indices, in the order given (default:
    all 13). ``ValueError`` for an unknown index or an empty choice."""
    by_index = {loc.index: loc for loc in load_locations()}
    chosen = list(by_index) if locations is None else list(locations)
    unknown = [i for i in chosen if i not in by_index]
    if unknown or not chosen:
        raise ValueError(f"unknown locations {unknown}; known 1..{len(by_index)}")
    return [by_index[i] for i in chosen]


def goalie_start(loc: Location) -> fld.Start:
    """The goalie trial at ``loc``: goalie in goal, shooter behind the ball facing the goal.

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


def trial_seed(seed: int, location: int, trial: int) -> int:
    """Independent, order-free seed of one trial."""
    return int(np.random.SeedSequence([seed, location, trial]).generate_state(1)[0])


@dataclass(frozen=True, slots=True)
class TrialResult:
    """One trial: where, which, seed, outcome and how long it took (ticks)."""

    location: int
    trial: int
    seed: int
    success: bool
    outcome: str  # "goal", "timeout", "saved", "conceded", "no_shot"
    ticks: int


@dataclass(frozen=True, slots=True)
class LocationResult:
    """Successes over trials at one location."""

    location: int
    name: str
    successes: int
    trials: int


@dataclass(frozen=True)
class FieldTestResult:
    """A whole field test, per location and in total (thesis Table 5.1 row)."""

    controller: str
    task: str
    seed: int
    trials_per_location: int
    per_location: list[LocationResult]
    trials: list[TrialResult] = field(repr=False)

    @property
    def successes(self) -> int:
        return sum(r.successes for r in self.per_location)

    @property
    def attempts(self) -> int:
        return sum(r.trials for r in self.per_location)

    @property
    def success_rate(self) -> float:
        """Share of successful trials, in [0, 1]."""
        return self.successes / self.attempts if self.attempts else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "task": self.task,
            "seed": self.seed,
            "trials_per_location": self.trials_per_location,
            "success_rate": self.success_rate,
            "successes": self.successes,
            "attempts": self.attempts,
            "per_location": [asdict(r) for r in self.per_location],
            "trials": [asdict(t) for t in self.trials],
        }

    def table(self) -> str:
        """The result as one row of thesis Table 5.1: ``s/n`` per location, then %."""
        head = "LOCATION".ljust(10) + "".join(f"{r.location:>5}" for r in self.per_location)
        row = self.controller.upper().ljust(10) + "".join(
            f"{r.successes}/{r.trials}".rjust(5) for r in self.per_location
        )
        return f"{head}{'%':>6}\n{row}{round(100 * self.success_rate):>6}"


def run_trial(
    policy: Policy,
    task: str,
    start: fld.Start,
    seed: int,
    *,
    max_ticks: int = TRIAL_TICKS,
    config: AiboConfig | None = None,
    recorder: Recorder | None = None,
) -> tuple[bool, str, int]:
    """Run one trial; returns (success, outcome, ticks used).

    ``recorder(perception, action, policy)`` is called on every tick (for collecting
    demonstrations).
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if config is None:
        config = GOALIE_TEST_CONFIG if task == "goalie" else FIELD_TEST_CONFIG
    env = AiboSoccer(config)
    p = env.reset(seed=seed, start=start)
    if hasattr(policy, "reset"):
        policy.reset()
    shooter = Shooter() if task == "goalie" else None
    shot_tick: int | None = None
    rest = 0
    for t in range(1, max_ticks + 1):
        a = np.asarray(policy.act(p), dtype=float)
        if recorder is not None:
            recorder(p, a, policy)
        if shooter is not None:
            env.set_other_action(shooter.act(env.other_perception()))
        p = env.step(a)
        events = env.info()["events"]
        if task == "score":
            if "goal" in events:
                return True, "goal", t
            continue
        if "goal" in events:
            return False, "conceded", t
        if shot_tick is None:
            if "other_kick_hit" in events:
                shot_tick = t
            continue
        b = env.true_state()["ball"]
        rest = rest + 1 if math.hypot(b["vx"], b["vy"]) < REST_SPEED else 0
        if rest >= REST_TICKS:
            return True, "saved", t
    if task == "score":
        return False, "timeout", max_ticks
    return (shot_tick is not None), ("saved" if shot_tick is not None else "no_shot"), max_ticks


def run_field_test(
    make_controller: Callable[[], Policy],
    task: str,
    trials_per_location: int = 3,
    seed: int = 0,
    *,
    locations: Sequence[int] | None = None,
    progress: Progress | None = None,
    max_ticks: int = TRIAL_TICKS,
    config: AiboConfig | None = None,
    name: str | None = None,
    recorder: Recorder | None = None,
) -> FieldTestResult:
    """The field test: ``trials_per_location`` trials from each chosen location.

    Parameters
    ----------
    make_controller
        Builds a fresh policy (called once per trial, so no state leaks between trials).
    task
        ``"score"`` or ``"goalie"``.
    trials_per_location
        Thesis: 3 for the scorers, 5 for the goalie.
    seed
        Fixes placement and all noise of every trial.
    locations
        1-based location indices (default: all 13).
    progress
        ``progress(done, total)`` after each trial.
    recorder
        ``recorder(perception, action, policy)`` on every tick of every trial.

    Returns
    -------
    FieldTestResult
        Per-location successes; ``success_rate`` the total share.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if trials_per_location < 1:
        raise ValueError("trials_per_location must be >= 1")
    chosen = choose_locations(locations)
    total = len(chosen) * trials_per_location
    trials: list[TrialResult] = []
    per_location: list[LocationResult] = []
    label = name
    for loc in chosen:
        i = loc.index
        start = goalie_start(loc) if task == "goalie" else loc.start
        wins = 0
        for k in range(trials_per_location):
            policy = make_controller()
            if label is None:
                label = getattr(policy, "name", type(policy).__name__)
            s = trial_seed(seed, i, k)
            ok, outcome, ticks = run_trial(
                policy, task, start, s, max_ticks=max_ticks, config=config, recorder=recorder
            )
            wins += ok
            trials.append(TrialResult(i, k, s, ok, outcome, ticks))
            if progress is not None:
                progress(len(trials), total)
        per_location.append(LocationResult(i, loc.name, wins, trials_per_location))
    return FieldTestResult(str(label), task, seed, trials_per_location, per_location, trials)


def collect_demonstrations(
    make_controller: Callable[[], Policy],
    task: str = "score",
    *,
    locations: Sequence[int] | None = None,
    trials_per_location: int = 1,
    seed: int = 0,
    max_ticks: int = TRIAL_TICKS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Perception/action pairs of a controller over field-test trials (batch data, §5.1).

    Returns ``(perceptions (n, 24), actions (n, 10), states (n,))``, ``states`` the
    controller's FSM state index on each tick (0 for reactive controllers).
    """
    X: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    S: list[int] = []

    def rec(p: np.ndarray, a: np.ndarray, policy: Any) -> None:
        X.append(p.copy())
        Y.append(a.copy())
        S.append(int(getattr(policy, "state_index", 0)))

    run_field_test(
        make_controller,
        task,
        trials_per_location,
        seed,
        locations=locations,
        max_ticks=max_ticks,
        recorder=rec,
    )
    return np.array(X), np.array(Y), np.array(S)


def render_starts(outdir: Path) -> list[Path]:
    """Draw each location's scorer start (robot, ball, camera footprint) without placement
    noise to ``outdir/start_NN.png``; returns the paths written."""
    from PIL import ImageDraw

    from backend.sim.render import render_image

    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for loc in load_locations():
        env = AiboSoccer()
        env.reset(seed=0, start=loc.start)
        img = render_image(env)
        draw = ImageDraw.Draw(img)
        draw.rectangle([0, 0, img.width, 16], fill=(40, 40, 40))
        draw.text((6, 3), f"location {loc.index}: {loc.name}", fill=(255, 255, 255))
        path = outdir / f"start_{loc.index:02d}.png"
        img.save(path)
        paths.append(path)
    return paths


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--render-starts", type=Path, metavar="DIR", help="draw the 13 starts")
    args = ap.parse_args(argv)
    if args.render_starts is None:
        ap.error("nothing to do (use --render-starts DIR; for trials see backend.sim.evaluate)")
    for p in render_starts(args.render_starts):
        print(p)


if __name__ == "__main__":
    main()
