"""The standard field test of thesis §5 (Figure 5.3, Table 5.1): 13 start locations.

Each location (``backend/sim/data/start_locations.json``) places the ball and the robot
somewhere on the field; every trial adds placement noise and runs for at most
``TRIAL_TICKS`` = 2.5 simulated minutes (4500 ticks at 30 Hz), ending early on success.

Games
-----
The tasks and their games are :mod:`backend.sim.task`: a trial is played on
:meth:`Task.make_platform <backend.sim.task.Task.make_platform>`, the same game a live
session of the task plays, and decided by its :class:`~backend.sim.task.Referee`.

``"score"``
    The controller drives the robot from the location's pose; success is a goal.
``"goalie"``
    The controller is the goalie, started centred in front of the goal facing the field;
    the ball is at the location and the scripted :class:`~backend.sim.controllers.shooter.
    Shooter` (the second robot, placed behind the ball facing the goal centre) dribbles it
    into range and shoots once. Success is the shot blocked or cleared: the ball comes to
    rest, or the trial ends, without a goal. A trial in which the shooter never shoots is
    not a success (``outcome == "no_shot"``).

Locations are numbered 1 … 13. Seeds are derived from ``(seed, location, trial)``
(:func:`~backend.sim.task.trial_seed`), so a field test is reproducible and its trials
independent of the order they run in. The referee (goal, shot, ball at rest) reads the
simulator's true state; the controllers never do — they get the perception only.

``python -m backend.sim.field_test --render-starts docs/img`` draws the 13 locations.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from backend.sim import field as fld
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.task import (
    FIELD_TEST_CONFIG,
    GAMES,
    GOALIE_TEST_CONFIG,
    GOALIE_X,
    REST_SPEED,
    REST_TICKS,
    SHOOTER_GAP,
    SHOT_MAX_Y,
    TRIAL_TICKS,
    Location,
    Task,
    choose_locations,
    game_task,
    load_locations,
    trial_seed,
)


class Policy(Protocol):
    """Anything that maps a 24-D perception to a 10-D actuation (a controller, a learner
    adapter); ``reset`` is called before each trial if present."""

    def act(self, perception: np.ndarray) -> np.ndarray: ...


Recorder = Callable[[np.ndarray, np.ndarray, Any], None]
Progress = Callable[[int, int], None]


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
    task: str | Task,
    start: fld.Start,
    seed: int,
    *,
    max_ticks: int | None = None,
    config: AiboConfig | None = None,
    recorder: Recorder | None = None,
) -> tuple[bool, str, int]:
    """Run one trial of ``task`` (a :class:`~backend.sim.task.Task`, a task name or a game
    name, ``"score"`` / ``"goalie"``) on the task's own game
    (:meth:`~backend.sim.task.Task.make_platform`: its noise, its shooter, its referee);
    returns (success, outcome, ticks used). The trial ends at the referee's decision or
    after ``max_ticks`` (default: the task's 4500).

    ``recorder(perception, action, policy)`` is called on every tick (for collecting
    demonstrations).
    """
    t = game_task(task)
    limit = t.trial_ticks if max_ticks is None else max_ticks
    env = t.make_platform(config)
    p = env.reset(seed=seed, start=start)
    if hasattr(policy, "reset"):
        policy.reset()
    for _ in range(limit):
        a = np.asarray(policy.act(p), dtype=float)
        if recorder is not None:
            recorder(p, a, policy)
        p = env.step(a)
        if env.referee.outcome is not None:
            ok, outcome = env.referee.verdict()
            return ok, outcome, env.tick
    ok, outcome = env.referee.verdict()
    return ok, outcome, limit


def run_field_test(
    make_controller: Callable[[], Policy],
    task: str | Task,
    trials_per_location: int = 3,
    seed: int = 0,
    *,
    locations: Sequence[int] | None = None,
    progress: Progress | None = None,
    max_ticks: int | None = None,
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
        A :class:`~backend.sim.task.Task`, a task name (``ugs``, ``mgs``, ``goalie``) or a
        game name (``"score"``, ``"goalie"``): the starts, noise, shooter and referee.
    trials_per_location
        Thesis: 3 for the scorers, 5 for the goalie (``Task.trials_per_location``).
    seed
        Fixes placement and all noise of every trial (:func:`~backend.sim.task.trial_seed`).
    locations
        1-based location indices (default: all 13).
    progress
        ``progress(done, total)`` after each trial.
    max_ticks
        Trial length (default: the task's 4500 ticks = 2.5 minutes).
    recorder
        ``recorder(perception, action, policy)`` on every tick of every trial.

    Returns
    -------
    FieldTestResult
        Per-location successes; ``success_rate`` the total share; ``task`` the game name.
    """
    t = game_task(task)
    if trials_per_location < 1:
        raise ValueError("trials_per_location must be >= 1")
    chosen = choose_locations(None if locations is None else list(locations))
    total = len(chosen) * trials_per_location
    trials: list[TrialResult] = []
    per_location: list[LocationResult] = []
    label = name
    for loc in chosen:
        i = loc.index
        start = t.start(loc)
        wins = 0
        for k in range(trials_per_location):
            policy = make_controller()
            if label is None:
                label = getattr(policy, "name", type(policy).__name__)
            s = trial_seed(seed, i, k)
            ok, outcome, ticks = run_trial(
                policy, t, start, s, max_ticks=max_ticks, config=config, recorder=recorder
            )
            wins += ok
            trials.append(TrialResult(i, k, s, ok, outcome, ticks))
            if progress is not None:
                progress(len(trials), total)
        per_location.append(LocationResult(i, loc.name, wins, trials_per_location))
    return FieldTestResult(str(label), t.game, seed, trials_per_location, per_location, trials)


def collect_demonstrations(
    make_controller: Callable[[], Policy],
    task: str | Task = "score",
    *,
    locations: Sequence[int] | None = None,
    trials_per_location: int = 1,
    seed: int = 0,
    max_ticks: int | None = None,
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


__all__ = [
    "FIELD_TEST_CONFIG",
    "GAMES",
    "GOALIE_TEST_CONFIG",
    "GOALIE_X",
    "REST_SPEED",
    "REST_TICKS",
    "SHOOTER_GAP",
    "SHOT_MAX_Y",
    "TRIAL_TICKS",
    "FieldTestResult",
    "Location",
    "LocationResult",
    "Policy",
    "TrialResult",
    "choose_locations",
    "collect_demonstrations",
    "load_locations",
    "run_field_test",
    "run_trial",
    "trial_seed",
]


if __name__ == "__main__":
    main()
