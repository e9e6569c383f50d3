"""Crowd protocol (thesis §3.5.1, SPEC §8): many demonstrators of varied reliability teach
one policy through the real service.

Per seed ``s``:

1. **Collect.** A real server (``uvicorn``, :mod:`backend.local_server`) on a free loopback
   port with a fresh SQLite database. ``--bots`` headless bots (:mod:`backend.bots`), one
   guest account each, play the task over the public protocol for ``--seconds``: each
   plays trials from the start locations in turn (starting at a different one), the next
   trial after a goal or ``--episode-frames``. Their profiles (:data:`ROSTER`) differ in
   Gaussian noise, reaction lag, dropout and *unreliability* (a segment of
   ``--segment-frames`` demonstrated with a wrong, random action; see ``backend.bots``).
   Every tick is logged by the service with its session, hence its user.
2. **Read the log.** The demonstrated pairs of all sessions of the task, re-aligned to the
   frame each action answered (:mod:`backend.storage.demonstrations`), by demonstrator.
3. **Estimate reliability from the data alone** (:mod:`backend.crowd.reliability`): no
   access to the profiles.
4. **Train one policy** (the study's learner settings, :mod:`research.hyperparams`;
   the same cap of training points ``--max-points`` for every variant, in logged order,
   drawn as the product's crowd trainer draws them: :mod:`backend.crowd.training_set`,
   evenly over demonstrators and time) four ways: *pooled* (everybody alike), *weighted*
   (each demonstrator's share in proportion to their estimated reliability), *filtered*
   (only demonstrators with reliability ≥ ``--threshold``) and *oracle* (only the profiles
   that are reliable by construction — what one would do knowing the truth). Each is
   stored as a policy in the run's database (``policies``, ``meta.protocol = "crowd"``).
5. **Evaluate** each policy and the task's HCC on the field test under seed ``s``
   (:func:`research.evaluate_policy.field_test_policy`) and the action MSE against
   held-out HCC demonstrations recorded under ``s + 2000``.

The truth for judging step 3 is each bot's mean squared difference between the actions it
sent and the noise-free HCC's answer to the same frames ([-1, 1] units): the estimate is
compared with it by rank (Spearman) and linear (Pearson, on logs) correlation.

``python -m research.train_crowd --task ugs [--bots 6] [--seconds 90] [--seeds 0 1 2]
[--learner sogp] [--max-points N] [--threshold 0.5] [--trials 1] [--locations 1,2,..]
[--starts 1,2,..] [--no-evaluate] [--db-dir DIR] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import secrets
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import pearsonr, spearmanr
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from backend.bots import BotConfig, BotResult, run_bot
from backend.crowd import training_set
from backend.crowd.learning import train
from backend.crowd.reliability import ReliabilityEstimate, estimate_reliability
from backend.local_server import local_server
from backend.sessions.snapshot import learner_to_bytes
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.sim.evaluate import parse_locations
from backend.sim.task import load_locations, n_locations
from backend.storage.demonstrations import DemonstrationLog, load_demonstrations
from backend.storage.models import PlaySession, Policy
from research.evaluate_policy import field_test_hcc, field_test_policy
from research.hyperparams import training_settings
from research.tasks import LEARNERS, TASKS, get_task
from research.train_batch import (
    HELDOUT_SEED_OFFSET,
    Demonstrations,
    make_learner,
    record_demonstrations,
)

BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
VARIANTS = ("pooled", "weighted", "filtered", "oracle")
Log = Callable[[str], None]


@dataclass(frozen=True)
class Profile:
    """A simulated demonstrator; ``reliable`` is the truth the oracle variant uses."""

    name: str
    noise: float = 0.0
    lag_ms: float = 0.0
    dropout: float = 0.0
    unreliable: float = 0.0
    reliable: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "noise": self.noise,
            "lag_ms": self.lag_ms,
            "dropout": self.dropout,
            "unreliable": self.unreliable,
            "reliable": self.reliable,
        }


ROSTER: tuple[Profile, ...] = (
    Profile("careful", noise=0.02),
    Profile("confused", unreliable=0.3, reliable=False),
    Profile("shaky", noise=0.15, reliable=False),
    Profile("laggy", noise=0.02, lag_ms=150, dropout=0.2),
    Profile("erratic", noise=0.05, unreliable=0.6, reliable=False),
    Profile("steady", noise=0.02, lag_ms=60),
)
"""The crowd, in order: ``--bots N`` takes the first N (cycling, with numbered names)."""


def roster(n: int) -> list[Profile]:
    """The first ``n`` profiles of :data:`ROSTER`, cycling."""
    if n < 2:
        raise ValueError("a crowd needs at least two demonstrators")
    out = []
    for i in range(n):
        p = ROSTER[i % len(ROSTER)]
        out.append(p if i < len(ROSTER) else replace(p, name=f"{p.name}{i // len(ROSTER) + 1}"))
    return out


@dataclass
class Demonstrator:
    """One bot of a run: its profile, account and what it really did."""

    profile: Profile
    user_id: int
    session_id: int
    frames_answered: int
    true_mse: float  # sent vs noise-free HCC answer, [-1, 1] units, per dimension


@dataclass
class CrowdData:
    """A finished collection: the demonstrators and the log read back from the database."""

    task: str
    seed: int
    database_url: str
    demonstrators: list[Demonstrator]
    log: DemonstrationLog
    seconds: float


def _true_mse(result: BotResult) -> tuple[int, float]:
    frames = sorted(result.actions)
    if not frames:
        return 0, math.nan
    sent = AIBO_ACTUATION.to_unit(np.array([result.actions[f] for f in frames]))
    clean = AIBO_ACTUATION.to_unit(np.array([result.clean_actions[f] for f in frames]))
    return len(frames), float(np.mean((sent - clean) ** 2))


def _starts_for(task: str, starts: Sequence[int] | None, i: int) -> tuple[int | None, ...]:
    if get_task(task).game == "goalie":
        return (None,)  # every trial the task's next shot (locations 1, 2, … in turn)
    idx = list(starts) if starts else list(range(1, n_locations() + 1))  # 1-based
    k = (2 * i) % len(idx)  # each bot begins elsewhere in the cycle
    return tuple(idx[k:] + idx[:k])


async def _run_bots(configs: list[BotConfig], seconds: float, say: Log) -> list[BotResult]:
    results = [BotResult() for _ in configs]
    stop_at = time.monotonic() + seconds
    outcomes = await asyncio.gather(
        *(run_bot(i, c, stop_at, r) for i, (c, r) in enumerate(zip(configs, results, strict=True))),
        return_exceptions=True,
    )
    for i, out in enumerate(outcomes):
        if isinstance(out, BaseException):
            raise RuntimeError(f"bot {i} failed: {type(out).__name__}: {out}") from out
    say("bots done: " + ", ".join(f"{len(r.actions)} answers/{r.ticks} frames" for r in results))
    return results


def collect(
    task: str,
    profiles: Sequence[Profile],
    seconds: float,
    seed: int,
    workdir: Path,
    *,
    segment_frames: int = 90,
    episode_frames: int | None = None,
    starts: Sequence[int] | None = None,
    log: Log | None = None,
) -> CrowdData:
    """Steps 1–2 of the protocol: run the crowd against a real server, read the log back."""
    say = log or (lambda _m: None)
    t = get_task(task)
    if episode_frames is None:
        episode_frames = 150 if t.game == "goalie" else 900
    workdir.mkdir(parents=True, exist_ok=True)
    db_path = workdir / f"crowd_{task}_seed{seed}.db"
    db_path.unlink(missing_ok=True)
    url = f"sqlite:///{db_path}"
    env = {
        "SECRET_KEY": secrets.token_urlsafe(32),
        "RGAME_ADMIN_USERNAME": "admin",
        "RGAME_ADMIN_PASSWORD": secrets.token_urlsafe(16),
        "RGAME_LEARNER_KIND": "sogp",
    }
    t0 = time.perf_counter()
    with local_server(
        url, workdir / f"server_seed{seed}.log", env=env, lifetime_s=seconds + 180
    ) as server:
        say(f"server {server.base}; {len(profiles)} bots for {seconds:g} s")
        configs = [
            BotConfig(
                url=server.base,
                controller=t.controller,
                seconds=seconds,
                noise=p.noise,
                lag_ms=p.lag_ms,
                dropout=p.dropout,
                unreliable=p.unreliable,
                segment_frames=segment_frames,
                learner="sogp",
                seed=seed,
                record=True,
                starts=_starts_for(task, starts, i),
                episode_frames=episode_frames,
            )
            for i, p in enumerate(profiles)
        ]
        results = asyncio.run(_run_bots(configs, seconds, say))
    # the server has stopped: its shutdown ended the sessions and flushed the writer
    engine = create_engine(url)
    try:
        with Session(engine) as db:
            rows = {
                pid: (sid, uid)
                for pid, sid, uid in db.execute(
                    select(PlaySession.public_id, PlaySession.id, PlaySession.user_id)
                )
            }
        demos = []
        for p, r in zip(profiles, results, strict=True):
            sid, uid = rows[r.session_id]
            n, mse = _true_mse(r)
            demos.append(Demonstrator(p, int(uid), int(sid), n, mse))
        data = load_demonstrations(engine, platform="aibo", task=task)
    finally:
        engine.dispose()
    if data is None:
        raise RuntimeError("the crowd left no demonstrations in the log")
    return CrowdData(task, seed, url, demos, data, time.perf_counter() - t0)


def training_indices(
    variant: str,
    users: np.ndarray,
    estimate: ReliabilityEstimate,
    reliable_users: Sequence[int],
    n: int,
    threshold: float,
) -> np.ndarray:
    """Sorted sample indices of one variant's training set (at most ``n``): the product's
    rule (:mod:`backend.crowd.training_set`, what the crowd trainer uses), and for the
    oracle the same draw over the reliable profiles only."""
    if variant == "oracle":
        return training_set.select(users, {int(u): 1.0 for u in reliable_users}, n)
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {list(VARIANTS)}")
    return training_set.training_indices(variant, users, estimate, n, threshold)


def heldout_errors(learner: Any, heldout: Demonstrations) -> np.ndarray:
    """Per held-out tick, the squared error of the learner's [-1, 1]-scaled action, averaged
    over the dimensions (its mean is :func:`~research.evaluate_policy.action_mse`; the
    median says how well the policy matches where it has data, the mean is dominated by
    the states the crowd never visited)."""
    X, Y = heldout.unit()
    Y_hat, _ = learner.predict_many(X)
    return np.mean((np.asarray(Y_hat) - Y) ** 2, axis=1)


def _store_policy(url: str, learner: Any, name: str, meta: dict[str, Any]) -> int:
    engine = create_engine(url)
    try:
        with Session(engine) as db:
            p = Policy(
                name=name,
                kind=learner.kind,
                params=learner.config.model_dump(mode="json"),
                snapshot=learner_to_bytes(learner),
                points_seen=learner.n_seen_,
                meta=meta,
            )
            db.add(p)
            db.commit()
            return p.id
    finally:
        engine.dispose()


def _correlations(est: ReliabilityEstimate, demos: list[Demonstrator]) -> dict[str, float]:
    by_user = {d.user_id: d for d in demos}
    truth = np.array([by_user[int(u)].true_mse for u in est.demonstrators])
    ok = np.isfinite(truth)
    if ok.sum() < 3:
        return {"spearman": math.nan, "pearson_log": math.nan}
    noise = est.noise_var[ok]
    # reliability is the inverse of the noise; the truth's inverse is its mean squared error
    rho = float(spearmanr(noise, truth[ok]).statistic)
    r = float(pearsonr(np.log(noise), np.log(np.maximum(truth[ok], 1e-6))).statistic)
    return {"spearman": round(rho, 3), "pearson_log": round(r, 3)}


def run_seed(
    task: str,
    profiles: Sequence[Profile],
    seconds: float,
    seed: int,
    workdir: Path,
    *,
    kind: str = "sogp",
    max_points: int | None = None,
    threshold: float = 0.5,
    evaluate: bool = True,
    trials: int | None = 1,
    locations: Sequence[int] | None = None,
    starts: Sequence[int] | None = None,
    segment_frames: int = 90,
    episode_frames: int | None = None,
    log: Log | None = None,
) -> dict[str, Any]:
    """The whole protocol for one seed; returns its JSON-able result."""
    say = log or (lambda _m: None)
    data = collect(
        task,
        profiles,
        seconds,
        seed,
        workdir,
        segment_frames=segment_frames,
        episode_frames=episode_frames,
        starts=starts,
        log=say,
    )
    X = AIBO_PERCEPTION.to_unit(data.log.perceptions)
    Y = AIBO_ACTUATION.to_unit(data.log.actions)
    users = data.log.users
    t0 = time.perf_counter()
    est = estimate_reliability(X, Y, users, seed=seed)
    est_s = time.perf_counter() - t0
    corr = _correlations(est, data.demonstrators)
    say(f"seed {seed}: reliability {est.to_dict()} ({est_s:.1f} s); {corr}")
    n = max_points or training_settings(task, kind).max_points_per_state
    reliable = [d.user_id for d in data.demonstrators if d.profile.reliable]
    heldout = (
        record_demonstrations(task, seed + HELDOUT_SEED_OFFSET, locations=locations)
        if evaluate
        else None
    )
    counts = data.log.counts()
    out: dict[str, Any] = {
        "seed": seed,
        "collect_seconds": round(data.seconds, 1),
        "estimate_seconds": round(est_s, 2),
        "samples": len(data.log),
        "demonstrators": [
            {
                "user_id": d.user_id,
                **d.profile.to_dict(),
                "samples": counts.get(d.user_id, 0),
                "true_mse": round(d.true_mse, 5),
                **est.to_dict().get(str(d.user_id), {}),
            }
            for d in data.demonstrators
        ],
        "correlation": corr,
        "variants": {},
    }
    if evaluate:
        t0 = time.perf_counter()
        hcc = field_test_hcc(task, seed, trials, locations)
        out["hcc"] = {
            "success_rate": round(hcc.success_rate, 4),
            "per_location": [r.successes for r in hcc.per_location],
        }
        say(f"seed {seed}: hcc {hcc.success_rate:.2f} ({time.perf_counter() - t0:.0f} s)")
    for variant in VARIANTS:
        idx = training_indices(variant, users, est, reliable, n, threshold)
        learner = make_learner(task, kind, seed)
        # The crowd trainer's own training step (it consolidates a learner that can).
        train_s = train(learner, X[idx], Y[idx])
        ids, n_per = np.unique(users[idx], return_counts=True)
        used = {str(int(u)): int(c) for u, c in zip(ids, n_per, strict=True)}
        row: dict[str, Any] = {
            "training_points": len(idx),
            "by_demonstrator": used,
            "train_seconds": round(train_s, 1),
        }
        row["policy_id"] = _store_policy(
            data.database_url,
            learner,
            f"crowd-{task}-{variant}-seed{seed}",
            {"protocol": "crowd", "task": task, "platform": "aibo", "variant": variant,
             "seed": seed, "by_demonstrator": used, "reliability": est.to_dict()},
        )  # fmt: skip
        if evaluate and heldout is not None:
            t0 = time.perf_counter()
            ft = field_test_policy(learner, task, seed, trials, locations)
            row["success_rate"] = round(ft.success_rate, 4)
            row["per_location"] = [r.successes for r in ft.per_location]
            err = heldout_errors(learner, heldout)
            row["mse"] = round(float(err.mean()), 5)  # = evaluate_policy.action_mse
            row["mse_median"] = round(float(np.median(err)), 6)
            row["evaluate_seconds"] = round(time.perf_counter() - t0, 1)
        out["variants"][variant] = row
        say(f"seed {seed}: {variant} {row}")
    return out


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and sample standard deviation over seeds of each variant's figures."""

    def stats(values: list[float]) -> dict[str, float]:
        v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
        if not len(v):
            return {"mean": math.nan, "std": math.nan}
        return {
            "mean": round(float(v.mean()), 5),
            "std": round(float(v.std(ddof=1)) if len(v) > 1 else 0.0, 5),
        }

    out: dict[str, Any] = {}
    for variant in VARIANTS:
        rows = [r["variants"][variant] for r in runs]
        out[variant] = {
            key: stats([row.get(key) for row in rows])
            for key in ("success_rate", "mse", "mse_median", "training_points")
            if any(key in row for row in rows)
        }
    if all("hcc" in r for r in runs):
        out["hcc"] = {"success_rate": stats([r["hcc"]["success_rate"] for r in runs])}
    out["spearman"] = stats([r["correlation"]["spearman"] for r in runs])
    out["pearson_log"] = stats([r["correlation"]["pearson_log"] for r in runs])
    return out


def _positive(text: str) -> float:
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError("must be a positive number")
    return v


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m research.train_crowd",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--task", default="ugs", choices=sorted(TASKS))
    ap.add_argument("--bots", type=int, default=len(ROSTER), help="demonstrators (>= 2)")
    ap.add_argument("--seconds", type=_positive, default=90.0, help="of play per seed")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--learner", default="sogp", choices=list(LEARNERS))
    ap.add_argument("--max-points", type=int, default=None, help="training points per variant")
    ap.add_argument("--threshold", type=float, default=0.5, help="filtered: reliability >= this")
    ap.add_argument("--trials", type=int, default=1, help="field-test trials per location")
    ap.add_argument("--locations", type=parse_locations, default=None, help="field test")
    ap.add_argument("--starts", type=parse_locations, default=None, help="bots' start cycle")
    ap.add_argument("--segment-frames", type=int, default=90, help="unreliability segments")
    ap.add_argument("--episode-frames", type=int, default=None, help="longest bot trial")
    ap.add_argument("--no-evaluate", action="store_true", help="skip field test and MSE")
    ap.add_argument("--db-dir", default=None, help="keep the runs' databases here")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    if args.bots < 2:
        ap.error("--bots must be >= 2 (reliability is judged against the others)")
    if not 0 < args.threshold <= 1:
        ap.error("--threshold must be in (0, 1]")
    for name in ("trials", "max_points", "segment_frames", "episode_frames"):
        v = getattr(args, name)
        if v is not None and v < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")
    known = {loc.index for loc in load_locations()}
    for name in ("locations", "starts"):
        v = getattr(args, name)
        if v is not None and (not v or not set(v) <= known):
            ap.error(f"--{name} must name locations among 1..{len(known)}")

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    runs = []
    with tempfile.TemporaryDirectory(prefix="rgame-crowd-") as tmp:
        workdir = Path(args.db_dir) if args.db_dir else Path(tmp)
        for seed in args.seeds:
            runs.append(
                run_seed(
                    args.task,
                    roster(args.bots),
                    args.seconds,
                    seed,
                    workdir,
                    kind=args.learner,
                    max_points=args.max_points,
                    threshold=args.threshold,
                    evaluate=not args.no_evaluate,
                    trials=args.trials,
                    locations=args.locations,
                    starts=args.starts,
                    segment_frames=args.segment_frames,
                    episode_frames=args.episode_frames,
                    log=say,
                )
            )
    summary = summarize(runs)
    for r in runs:
        for d in r["demonstrators"]:
            noise, rel = d.get("noise_var", math.nan), d.get("reliability", math.nan)
            print(
                f"seed {r['seed']} user {d['user_id']:>3} {d['name']:<9} samples "
                f"{d['samples']:>5}  true mse {d['true_mse']:.4f}  est σ² {noise:.4f}  "
                f"reliability {rel:.3f}"
            )
    for variant in VARIANTS:
        s = summary[variant]
        print(f"{variant:<9} " + "  ".join(f"{k} {v['mean']} ± {v['std']}" for k, v in s.items()))
    print(f"spearman {summary['spearman']}  pearson(log) {summary['pearson_log']}")
    out = {
        "protocol": "crowd",
        "task": args.task,
        "learner": args.learner,
        "bots": args.bots,
        "seconds": args.seconds,
        "seeds": args.seeds,
        "runs": runs,
        "summary": summary,
        "wall_seconds": round(time.perf_counter() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    if not any(v in os.environ for v in BLAS_THREAD_VARS):
        # numpy is loaded by now (the package imports it), too late to pin its BLAS threads
        # from here; threads spinning on the small solves cost ~100x on a loaded machine.
        # Start again with one thread (an explicit setting in the environment wins).
        os.environ.update(dict.fromkeys(BLAS_THREAD_VARS, "1"))
        os.execv(sys.executable, [sys.executable, "-m", "research.train_crowd", *sys.argv[1:]])
    raise SystemExit(main())
