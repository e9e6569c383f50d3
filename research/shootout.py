"""Shootout (thesis §5.4.2; SPEC §8): a scorer against a goalie, two robots on one field.

From each of the 13 field-test locations the scorer (our robot) starts at the location's
robot pose with the ball at the location's ball spot, and the goalie (the second robot)
stands centred in front of the goal facing the field, exactly where the goalie field test
(:func:`backend.sim.task.shot_start`) puts it. Each trial runs for at most
``max_ticks`` and ends on a goal; a trial without a goal is a save. Either side may be the
hand-coded controller of its task (``ugs`` / ``mgs`` scorer, ``goalie``) or a learned
policy (:class:`~backend.loop.policy.LearnedPolicy`, trained by the batch protocol or loaded
from a saved ``.npz``); :func:`run_shootout` plays every pairing of the given scorers and
goalies from the same seeded starts, so the pairings differ only in who plays.

Perception of the goalie. The second robot's perception
(:meth:`~backend.sim.aibo.AiboSoccer.other_perception`) is rendered from its own camera pose,
with our robot as the occluder, so it is egocentric like our robot's: a goalie policy trained
as "our" robot in the goalie field test sees the same 24-D world from the same spot as the
second robot here, with no mirroring to do (the field has one goal, which it faces away
from in both cases). ``tests/test_shootout.py`` checks this equality with the two robots'
poses swapped. One difference is left: the second robot's perception is noise-free (the
simulator draws no random numbers for it), while the field test's goalie sees with sensing
noise.

Several seeds. :func:`pool_shootouts` pools the runs of several seeds (each with its own
trained players and trial seeds) per pairing: goals summed over seeds and per location, and
the mean and sample standard deviation of the per-seed scoring rate.

The thesis' own pairing. ``--scorer mgs --scorer-learner roger_meta`` makes the learned
scorer ROGER meta-experts under the MGS HCC's transitioner (:func:`meta_expert_scorer`, the
§5.3.2 protocol), against the goalie of ``--learner`` (SOGP by default), as in §5.4.2.

``python -m research.shootout [--scorer ugs|mgs] [--learner sogp] [--scorer-learner
sogp|roger|lwpr|roger_meta] [--scorer-model F.npz] [--goalie-model F.npz] [--trials N]
[--locations 1,2,..] [--max-ticks T] [--seed S | --seeds S1 S2 ..] [--json]``
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np

from backend.learners.base import Learner
from backend.learners.registry import load_learner
from backend.loop.policy import LearnedPolicy
from backend.sim import field as fld
from backend.sim.aibo import AiboConfig, AiboSoccer
from backend.sim.controllers import make_controller
from backend.sim.evaluate import parse_locations
from backend.sim.field_test import (
    FIELD_TEST_CONFIG,
    GOALIE_X,
    TRIAL_TICKS,
    Location,
    Policy,
    choose_locations,
    trial_seed,
)

SHOOTOUT_TICKS = 900
"""Default trial length: 30 s at 30 Hz (the admin field evaluation's default)."""
SCORER_CONTROLLERS = ("ugs", "mgs")
META_SCORER = "roger_meta"
"""The thesis' shootout scorer: ROGER meta-experts under the MGS HCC's transitioner."""
LEARNER_KINDS = ("sogp", "roger", "lwpr")


@dataclass(frozen=True)
class Player:
    """One side of a pairing: a label, whether it is learned, and a factory of fresh
    policies (called once per trial so that no controller state leaks between trials)."""

    name: str
    learned: bool
    make: Callable[[], Policy] = field(repr=False, compare=False)

    @classmethod
    def hcc(cls, controller: str) -> Player:
        """The hand-coded controller ``controller`` (``ugs``, ``mgs`` or ``goalie``)."""
        make_controller(controller)  # unknown names fail here, not in the first trial
        return cls(f"hcc {controller}", False, lambda: make_controller(controller))

    @classmethod
    def of_learner(cls, learner: Learner, name: str | None = None) -> Player:
        """A trained learner as a policy (predicting never changes it, so trials share it)."""
        label = name or f"learned {getattr(learner, 'kind', 'policy')}"
        return cls(label, True, lambda: LearnedPolicy(learner, name=label))


def shootout_start(loc: Location) -> fld.Start:
    """The shootout at ``loc``: scorer and ball as in the score field test, the goalie in
    its goal facing the field as in the goalie field test."""
    s = loc.start
    return fld.Start(
        robot_x=s.robot_x,
        robot_y=s.robot_y,
        robot_heading=s.robot_heading,
        ball_x=s.ball_x,
        ball_y=s.ball_y,
        other_x=GOALIE_X,
        other_y=0.0,
        other_heading=math.pi,
        other_role="goalie",
    )


@dataclass(frozen=True, slots=True)
class ShotResult:
    """One trial: where, which, seed, outcome (``goal`` / ``saved``), ticks used, and how
    often the goalie blocked or kicked the ball away."""

    location: int
    trial: int
    seed: int
    goal: bool
    outcome: str
    ticks: int
    goalie_blocks: int
    goalie_clears: int


def run_shot(
    scorer: Policy,
    goalie: Policy,
    start: fld.Start,
    seed: int,
    *,
    max_ticks: int = SHOOTOUT_TICKS,
    config: AiboConfig | None = None,
) -> tuple[bool, int, int, int]:
    """One shootout trial; returns (goal, ticks used, goalie blocks, goalie clears).

    The referee reads the simulator's true state; both policies get perceptions only.
    """
    if not start.has_other:
        raise ValueError("a shootout start needs the goalie as the second robot")
    env = AiboSoccer(config or FIELD_TEST_CONFIG)
    p = env.reset(seed=seed, start=start)
    for pol in (scorer, goalie):
        if hasattr(pol, "reset"):
            pol.reset()
    blocks = clears = 0
    for t in range(1, max_ticks + 1):
        # Both robots act on what they see at the same instant, then the world steps once.
        env.set_other_action(np.asarray(goalie.act(env.other_perception()), dtype=float))
        p = env.step(np.asarray(scorer.act(p), dtype=float))
        events = env.info()["events"]
        blocks += "other_block" in events
        clears += "other_kick_hit" in events
        if "goal" in events:
            return True, t, blocks, clears
    return False, max_ticks, blocks, clears


@dataclass(frozen=True)
class PairingResult:
    """All trials of one scorer against one goalie."""

    scorer: str
    goalie: str
    scorer_learned: bool
    goalie_learned: bool
    trials: list[ShotResult] = field(repr=False)

    @property
    def goals(self) -> int:
        return sum(t.goal for t in self.trials)

    @property
    def attempts(self) -> int:
        return len(self.trials)

    @property
    def saves(self) -> int:
        return self.attempts - self.goals

    def per_location(self) -> dict[int, int]:
        """Goals per location index."""
        out: dict[int, int] = {}
        for t in self.trials:
            out[t.location] = out.get(t.location, 0) + t.goal
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "scorer": self.scorer,
            "goalie": self.goalie,
            "scorer_learned": self.scorer_learned,
            "goalie_learned": self.goalie_learned,
            "goals": self.goals,
            "attempts": self.attempts,
            "saves": self.saves,
            "per_location": {str(k): v for k, v in self.per_location().items()},
            "trials": [asdict(t) for t in self.trials],
        }


class _Pairing(Protocol):
    @property
    def scorer(self) -> str: ...

    @property
    def goalie(self) -> str: ...


_P = TypeVar("_P", bound=_Pairing)


def _find_pairing(pairings: Sequence[_P], scorer: str, goalie: str) -> _P:
    """The pairing of ``scorer`` against ``goalie`` (``KeyError`` if it was not played)."""
    for r in pairings:
        if (r.scorer, r.goalie) == (scorer, goalie):
            return r
    raise KeyError(f"no pairing {scorer!r} vs {goalie!r}")


@dataclass(frozen=True)
class ShootoutResult:
    """Every pairing, from the same locations and seeds."""

    seed: int
    trials_per_location: int
    locations: list[int]
    max_ticks: int
    pairings: list[PairingResult]
    seconds: float = 0.0

    def pairing(self, scorer: str, goalie: str) -> PairingResult:
        return _find_pairing(self.pairings, scorer, goalie)

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "trials_per_location": self.trials_per_location,
            "locations": self.locations,
            "max_ticks": self.max_ticks,
            "seconds": round(self.seconds, 2),
            "pairings": [r.to_dict() for r in self.pairings],
        }

    def table(self) -> str:
        """One row per pairing: goals / attempts and goals per location."""
        w = max(len(f"{r.scorer} vs {r.goalie}") for r in self.pairings) + 2
        head = "PAIRING".ljust(w) + "".join(f"{i:>4}" for i in self.locations) + "   GOALS"
        rows = [head]
        for r in self.pairings:
            per = r.per_location()
            rows.append(
                f"{r.scorer} vs {r.goalie}".ljust(w)
                + "".join(f"{per.get(i, 0):>4}" for i in self.locations)
                + f"   {r.goals}/{r.attempts}"
            )
        return "\n".join(rows)


def run_shootout(
    scorers: Sequence[Player],
    goalies: Sequence[Player],
    trials_per_location: int = 1,
    seed: int = 0,
    *,
    locations: Sequence[int] | None = None,
    max_ticks: int = SHOOTOUT_TICKS,
    config: AiboConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ShootoutResult:
    """Every scorer against every goalie, ``trials_per_location`` trials per location.

    Trial ``k`` at location ``i`` has seed ``trial_seed(seed, i, k)`` in every pairing, so
    placement and noise are the same for all pairings and only the players differ.

    Raises
    ------
    ValueError
        No players, unknown locations, or ``trials_per_location`` / ``max_ticks`` < 1.
    """
    if not scorers or not goalies:
        raise ValueError("give at least one scorer and one goalie")
    if trials_per_location < 1 or max_ticks < 1:
        raise ValueError("trials_per_location and max_ticks must be >= 1")
    chosen = choose_locations(locations)
    t0 = time.perf_counter()
    total = len(scorers) * len(goalies) * len(chosen) * trials_per_location
    done = 0
    pairings = []
    for sc in scorers:
        for gk in goalies:
            shots = []
            for loc in chosen:
                i = loc.index
                start = shootout_start(loc)
                for k in range(trials_per_location):
                    s = trial_seed(seed, i, k)
                    goal, ticks, blocks, clears = run_shot(
                        sc.make(), gk.make(), start, s, max_ticks=max_ticks, config=config
                    )
                    outcome = "goal" if goal else "saved"
                    shots.append(ShotResult(i, k, s, goal, outcome, ticks, blocks, clears))
                    done += 1
                    if progress is not None:
                        progress(done, total)
            pairings.append(PairingResult(sc.name, gk.name, sc.learned, gk.learned, shots))
    return ShootoutResult(
        seed,
        trials_per_location,
        [loc.index for loc in chosen],
        max_ticks,
        pairings,
        time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class PooledPairing:
    """One pairing over several seeds: goals per seed and per location, summed."""

    scorer: str
    goalie: str
    scorer_learned: bool
    goalie_learned: bool
    seeds: list[int]
    goals_per_seed: list[int]
    attempts_per_seed: list[int]
    per_location: dict[int, int]
    """Goals per location index, summed over seeds."""
    attempts_per_location: dict[int, int]
    goals_after_block: int = 0
    """Goals scored in trials where the goalie had blocked at least once (rebounds)."""
    saves_with_block: int = 0
    """Saves (no goal in the trial) in which the goalie blocked at least once."""

    @property
    def goals(self) -> int:
        return sum(self.goals_per_seed)

    @property
    def attempts(self) -> int:
        return sum(self.attempts_per_seed)

    @property
    def rates(self) -> np.ndarray:
        """The scoring rate of each seed, in [0, 1]."""
        return np.asarray(self.goals_per_seed, float) / np.asarray(self.attempts_per_seed)

    @property
    def rate_mean(self) -> float:
        return float(self.rates.mean())

    @property
    def rate_sd(self) -> float:
        """Sample standard deviation over seeds (0 for one seed)."""
        r = self.rates
        return float(r.std(ddof=1)) if len(r) > 1 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "scorer": self.scorer,
            "goalie": self.goalie,
            "scorer_learned": self.scorer_learned,
            "goalie_learned": self.goalie_learned,
            "goals": self.goals,
            "attempts": self.attempts,
            "saves": self.attempts - self.goals,
            "rate": round(self.goals / self.attempts, 4),
            "rate_mean": round(self.rate_mean, 4),
            "rate_sd": round(self.rate_sd, 4),
            "per_seed": [
                {"seed": s, "goals": g, "attempts": n, "rate": round(g / n, 4)}
                for s, g, n in zip(
                    self.seeds, self.goals_per_seed, self.attempts_per_seed, strict=True
                )
            ],
            "per_location": {str(k): v for k, v in self.per_location.items()},
            "attempts_per_location": {str(k): v for k, v in self.attempts_per_location.items()},
            "per_location_rate": {
                str(k): round(v / self.attempts_per_location[k], 4)
                for k, v in self.per_location.items()
            },
            "goals_after_block": self.goals_after_block,
            "saves_with_block": self.saves_with_block,
        }


@dataclass(frozen=True)
class PooledShootout:
    """The same pairings played under several seeds, pooled per pairing."""

    seeds: list[int]
    trials_per_location: int
    locations: list[int]
    max_ticks: int
    pairings: list[PooledPairing]
    seconds: float = 0.0
    """Shootout time summed over the seeds (training excluded)."""

    def pairing(self, scorer: str, goalie: str) -> PooledPairing:
        return _find_pairing(self.pairings, scorer, goalie)

    def to_dict(self) -> dict[str, Any]:
        return {
            "seeds": self.seeds,
            "trials_per_location": self.trials_per_location,
            "locations": self.locations,
            "max_ticks": self.max_ticks,
            "seconds": round(self.seconds, 2),
            "pairings": [r.to_dict() for r in self.pairings],
        }

    def table(self) -> str:
        """One row per pairing: goals per location and in all (pooled over seeds), and the
        per-seed rate's mean ± sd in %."""
        w = max(len(f"{r.scorer} vs {r.goalie}") for r in self.pairings) + 2
        head = (
            "PAIRING".ljust(w)
            + "".join(f"{i:>4}" for i in self.locations)
            + "     GOALS      %   ±sd"
        )
        rows = [f"pooled over seeds {self.seeds}, per location of {self._per_loc()}", head]
        for r in self.pairings:
            rows.append(
                f"{r.scorer} vs {r.goalie}".ljust(w)
                + "".join(f"{r.per_location.get(i, 0):>4}" for i in self.locations)
                + f"{f'{r.goals}/{r.attempts}':>10}"
                + f"{100 * r.rate_mean:7.0f}{100 * r.rate_sd:6.0f}"
            )
        return "\n".join(rows)

    def _per_loc(self) -> int:
        return self.trials_per_location * len(self.seeds)


def pool_shootouts(results: Sequence[ShootoutResult]) -> PooledShootout:
    """Pool shootouts of the same pairings, locations, trials and length over their seeds.

    Raises
    ------
    ValueError
        No results, a repeated seed, or results that differ in pairings, locations, trials
        per location or trial length.
    """
    if not results:
        raise ValueError("give at least one shootout to pool")
    first = results[0]
    seeds = [r.seed for r in results]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"repeated seeds {seeds}")
    names = [(p.scorer, p.goalie) for p in first.pairings]
    for r in results[1:]:
        same = (
            [(p.scorer, p.goalie) for p in r.pairings] == names
            and r.locations == first.locations
            and r.trials_per_location == first.trials_per_location
            and r.max_ticks == first.max_ticks
        )
        if not same:
            raise ValueError(
                f"seed {r.seed}'s shootout differs from seed {first.seed}'s in its pairings, "
                "locations, trials or length"
            )
    pooled = []
    for j, p0 in enumerate(first.pairings):
        runs = [r.pairings[j] for r in results]
        per_loc = {i: 0 for i in first.locations}
        att_loc = {i: 0 for i in first.locations}
        after_block = with_block = 0
        for run in runs:
            for t in run.trials:
                per_loc[t.location] += t.goal
                att_loc[t.location] += 1
                after_block += t.goal and t.goalie_blocks > 0
                with_block += not t.goal and t.goalie_blocks > 0
        pooled.append(
            PooledPairing(
                p0.scorer,
                p0.goalie,
                p0.scorer_learned,
                p0.goalie_learned,
                seeds,
                [run.goals for run in runs],
                [run.attempts for run in runs],
                per_loc,
                att_loc,
                after_block,
                with_block,
            )
        )
    return PooledShootout(
        seeds,
        first.trials_per_location,
        list(first.locations),
        first.max_ticks,
        pooled,
        sum(r.seconds for r in results),
    )


def meta_expert_scorer(
    task: str,
    seed: int,
    *,
    locations: Sequence[int] | None = None,
    max_ticks: int = TRIAL_TICKS,
) -> tuple[Player, dict[str, Any]]:
    """The thesis' §5.4.2 scorer: a batch-trained ROGER's experts grouped into meta-experts
    (plurality mapping, §5.3.2) acting under the task's HCC transitioner.

    Trained as the ``roger_meta`` row of ``evaluate_policy``: demonstrations under
    ``seed + 1000`` (from ``locations``, demonstration trials of ``max_ticks``; by default
    all locations and the field test's length), ROGER on them, then one SOGP per subtask.

    Raises
    ------
    ValueError
        The task's HCC has no subtasks (``ugs``).
    """
    from research.meta_experts import (
        MetaExpertPolicy,
        build_meta_experts,
        meta_expert_config,
    )
    from research.tasks import get_task
    from research.train_batch import (
        DEMO_SEED_OFFSET,
        record_demonstrations,
        train_batch,
        training_set,
    )

    controller = get_task(task).controller
    n_states = len(make_controller(controller).states)
    if n_states < 2:
        raise ValueError(f"meta-experts need a multi-state HCC; {task!r} has {n_states}")
    demos = record_demonstrations(
        task, seed + DEMO_SEED_OFFSET, locations=locations, max_ticks=max_ticks
    )
    res = train_batch(task, "roger", seed, demos=demos)
    X, Y, S = training_set(demos, "roger")  # exactly what the ROGER was trained on
    meta = build_meta_experts(
        res.learner, X, Y, S, n_states, config=meta_expert_config(res.learner, task)
    )
    player = Player(
        f"learned {task}",
        True,
        lambda: MetaExpertPolicy(meta, lambda: make_controller(controller)),
    )
    info = {"trained": res.summary(), "scorer": META_SCORER, "meta_experts": meta.summary()}
    return player, info


def _learned(task: str, kind: str, model: str | None, seed: int) -> tuple[Player, dict]:
    """A learned player: loaded from ``model``, or trained now by the batch protocol."""
    if model is not None:
        learner = load_learner(model)
        return Player.of_learner(learner, f"learned {task}"), {"model": model}
    from research.train_batch import train_batch

    res = train_batch(task, kind, seed)
    info = {"trained": res.summary()}
    return Player.of_learner(res.learner, f"learned {task}"), info


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m research.shootout", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--scorer", choices=SCORER_CONTROLLERS, default="ugs", help="HCC / task")
    ap.add_argument("--learner", choices=LEARNER_KINDS, default="sogp")
    ap.add_argument(
        "--scorer-learner",
        choices=(*LEARNER_KINDS, META_SCORER),
        default=None,
        help=f"the learned scorer's learner (default --learner; {META_SCORER}: the thesis' "
        "ROGER meta-experts, mgs only)",
    )
    ap.add_argument("--scorer-model", default=None, help="saved .npz scorer (else train)")
    ap.add_argument("--goalie-model", default=None, help="saved .npz goalie (else train)")
    ap.add_argument("--trials", type=int, default=1, help="trials per location")
    ap.add_argument("--locations", type=parse_locations, default=None, help="e.g. 1,2,5")
    ap.add_argument("--max-ticks", type=int, default=SHOOTOUT_TICKS, help="per trial, 30 Hz")
    seeds = ap.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, default=None, help="one seed (default 0)")
    seeds.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=None,
        help="several seeds, each with its own training; results pooled per pairing",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    seed_list = args.seeds if args.seeds is not None else [0 if args.seed is None else args.seed]
    if len(set(seed_list)) != len(seed_list):
        ap.error(f"--seeds repeats a seed: {seed_list}")
    scorer_kind = args.scorer_learner or args.learner
    if scorer_kind == META_SCORER and args.scorer_model is not None:
        ap.error(f"--scorer-learner {META_SCORER} trains its scorer; drop --scorer-model")
    t0 = time.perf_counter()
    runs: list[tuple[ShootoutResult, dict, dict]] = []
    try:
        for seed in seed_list:
            ts = time.perf_counter()
            if scorer_kind == META_SCORER:
                ls, s_info = meta_expert_scorer(args.scorer, seed)
            else:
                ls, s_info = _learned(args.scorer, scorer_kind, args.scorer_model, seed)
            lg, g_info = _learned("goalie", args.learner, args.goalie_model, seed)
            res = run_shootout(
                [ls, Player.hcc(args.scorer)],
                [lg, Player.hcc("goalie")],
                args.trials,
                seed,
                locations=args.locations,
                max_ticks=args.max_ticks,
            )
            runs.append((res, s_info, g_info))
            if len(seed_list) > 1:
                print(f"seed {seed}", flush=True)
                print(res.table(), flush=True)
                print(
                    f"seed {seed}: shootout {res.seconds:.1f} s, "
                    f"with training {time.perf_counter() - ts:.1f} s",
                    flush=True,
                )
    except (ValueError, OSError) as exc:
        ap.error(str(exc))
    pooled = pool_shootouts([r for r, _, _ in runs])
    total = time.perf_counter() - t0
    print(runs[0][0].table() if len(runs) == 1 else pooled.table())
    print(f"shootout {pooled.seconds:.1f} s, total with training {total:.1f} s")
    if args.json:
        print(json.dumps(_summary(runs, pooled, total)))
    return 0


def _summary(
    runs: Sequence[tuple[ShootoutResult, dict, dict]], pooled: PooledShootout, total: float
) -> dict[str, Any]:
    """The command's JSON: one seed keeps the single-run shape (``seed``, ``pairings`` with
    every trial, the policies' facts) and adds ``seeds`` and ``pooled``; several seeds give
    the pooled pairings, with each seed's run in full under ``runs``."""

    def one(res: ShootoutResult, s_info: dict, g_info: dict) -> dict[str, Any]:
        out = res.to_dict()
        out.update(scorer_policy=s_info, goalie_policy=g_info)
        return out

    if len(runs) == 1:
        out = one(*runs[0])
        out.update(seeds=pooled.seeds, pooled=pooled.to_dict()["pairings"])
    else:
        out = pooled.to_dict()
        out["pooled"] = out.pop("pairings")
        out["runs"] = [one(*r) for r in runs]
    out["total_seconds"] = round(total, 2)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
