"""The crowd teaches one robot, end to end: ``python -m bench.crowd [--tasks ugs goalie]
[--seconds 120] [--min-new-pairs 1500] [--eval-trials 1] [--check-trials 1]
[--plot docs/img/crowd_curve.png] [--json]``.

A real server (``uvicorn backend.main:app`` through :mod:`backend.local_server`, SQLite in a
temporary directory) runs with its crowd trainer on (``RGAME_CROWD_TRAINER=true``: the
worker process of :mod:`backend.crowd.process`, filtered mode, threshold 0.5). Per task, in
turn, a crowd of six headless bots (:mod:`backend.bots`, public protocol only, one guest
account each) plays for ``--seconds``: four reliable profiles (small noise, some lag and
dropout) and two unreliable ones (segments demonstrated with a wrong, held action: see
``backend/bots.py``), every trial from the next start location. Meanwhile the trainer
rebuilds the task's crowd policy every ``--min-new-pairs`` demonstrated pairs, field-tests
each version (13 locations × ``--eval-trials``, seed 0) and promotes it through the gate;
the bench prints each version's rate as it is decided (``GET /api/crowd/aibo/<task>/
versions``). After the bots stop it waits for a version that has learned from every pair.

``worse_promoted``: every promotion (version ``k`` replacing the current ``j``) is checked
on fresh trials (seed 1000, 13 × ``--check-trials``, in this process): it counts when
``k`` scored below ``j`` there beyond the noise of both measurements (one-sided
two-proportion z-test at 5 %, :func:`backend.crowd.gate.worse_beyond_noise`) — a promotion
that was worse on trials the gate never saw.

With ``--json`` the last line is ``{"ugs_over_hcc", "goalie_over_hcc", "versions",
"worse_promoted", "export_rows_per_s", "export_rss_mb", ...}``: the current crowd policy's
field-test rate over the HCC's on the same trials per task (null for a task not run), the
versions built, and the study export's figures (null: the study export is not part of this
run yet). ``--plot`` draws the learning curves (rate and learned / HCC against pairs).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import secrets
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from backend.bots import BotConfig, BotResult, run_bot
from backend.crowd.evaluation import FieldTestPlan, field_test
from backend.crowd.gate import worse_beyond_noise
from backend.local_server import local_server
from backend.sessions.snapshot import learner_from_bytes
from backend.sim.task import get_task, n_locations
from backend.storage.models import PlaySession, Policy, SampleRecord

ADMIN = ("admin", "bench-admin-password")


@dataclass(frozen=True)
class Profile:
    """A bot's demonstrating style (``backend.bots.BotConfig`` fields)."""

    name: str
    noise: float = 0.02
    lag_ms: float = 0.0
    dropout: float = 0.0
    unreliable: float = 0.0


CROWD: tuple[Profile, ...] = (
    Profile("careful"),
    Profile("steady", lag_ms=60),
    Profile("laggy", lag_ms=150, dropout=0.2),
    Profile("calm", noise=0.03),
    Profile("confused", unreliable=0.3),
    Profile("erratic", noise=0.05, unreliable=0.6),
)
"""Four reliable demonstrators and two unreliable ones."""


def _get(base: str, path: str, token: str) -> Any:
    req = urllib.request.Request(base + path, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def _login(base: str) -> str:
    body = json.dumps({"username": ADMIN[0], "password": ADMIN[1]}).encode()
    req = urllib.request.Request(
        base + "/api/auth/login", body, {"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())["access_token"]


def _starts(task: str, i: int) -> tuple[int | None, ...]:
    if get_task(task).game == "goalie":
        return (None,)  # every trial the task's next shot (locations 1, 2, … in turn)
    idx = list(range(1, n_locations() + 1))
    k = (2 * i) % len(idx)  # each bot begins elsewhere in the cycle
    return tuple(idx[k:] + idx[:k])


async def _crowd(base: str, task: str, seconds: float, seed: int) -> list[BotResult]:
    configs = [
        BotConfig(
            url=base,
            controller=task,
            seconds=seconds,
            noise=p.noise,
            lag_ms=p.lag_ms,
            dropout=p.dropout,
            unreliable=p.unreliable,
            learner="sogp",
            learning=False,  # the sessions only log: the crowd policy is the trainer's
            seed=seed + i,
            starts=_starts(task, i),
            episode_frames=150 if get_task(task).game == "goalie" else 900,
        )
        for i, p in enumerate(CROWD)
    ]
    results = [BotResult() for _ in configs]
    stop_at = time.monotonic() + seconds
    await asyncio.gather(*(run_bot(i, c, stop_at, r) for i, (c, r) in enumerate(
        zip(configs, results, strict=True))))  # fmt: skip
    return results


class Watcher(threading.Thread):
    """Prints each version of a scope as the trainer decides it."""

    def __init__(self, base: str, token: str, task: str) -> None:
        super().__init__(daemon=True)
        self.base, self.token, self.task = base, token, task
        self.stop = threading.Event()
        self.seen: set[int] = set()
        self.t0 = time.monotonic()

    def versions(self) -> list[dict[str, Any]]:
        return _get(self.base, f"/api/crowd/aibo/{self.task}/versions", self.token)

    def report(self) -> None:
        for v in reversed(self.versions()):
            if v["decided_at"] is None or v["number"] in self.seen:
                continue
            self.seen.add(v["number"])
            ft = v["field_test"]
            print(
                f"[{time.monotonic() - self.t0:6.1f}s] {self.task} v{v['number']}: "
                f"{v['status']:<8} rate {ft['success_rate']} (hcc {ft['hcc_rate']}, "
                f"learned/hcc {ft['learned_over_hcc']}), {v['participants']} participants, "
                f"{v['pairs_total']} pairs, {v['training_points']} points ({v['applied_mode']})",
                file=sys.stderr,
                flush=True,
            )

    def run(self) -> None:
        while not self.stop.wait(2.0):
            with contextlib.suppress(OSError):
                self.report()


def _caught_up(db_url: str, versions: list[dict[str, Any]], task: str) -> bool:
    """Whether a decided version has learned from every stored row of the task."""
    engine = create_engine(db_url)
    try:
        with Session(engine) as db:
            newest = db.scalar(
                select(func.max(SampleRecord.id))
                .join(PlaySession, PlaySession.id == SampleRecord.session_id)
                .where(PlaySession.task == task)
            )
    finally:
        engine.dispose()
    return any(
        v["decided_at"] is not None and v["window"]["through_sample_id"] >= (newest or 0)
        for v in versions
    )


def _check_promotions(
    db_url: str, task: str, versions: list[dict[str, Any]], trials: int
) -> tuple[int, list[dict[str, Any]]]:
    """Promotions re-tested on fresh trials (module docstring): (worse ones, details)."""
    promoted = sorted((v for v in versions if v["status"] == "promoted"), key=lambda v: v["number"])
    plan = FieldTestPlan(task, trials, None, None, seed=1000)
    engine = create_engine(db_url)
    rates: dict[int, tuple[int, int]] = {}
    try:
        with Session(engine) as db:
            for v in promoted:
                p = db.get(Policy, v["policy_id"])
                assert p is not None
                out = field_test(learner_from_bytes(p.snapshot), plan)
                rates[v["number"]] = (out.successes, out.trials)
    finally:
        engine.dispose()
    worse, rows = 0, []
    for old, new in itertools.pairwise(promoted):
        k, n = rates[new["number"]]
        k0, n0 = rates[old["number"]]
        bad = worse_beyond_noise((k, n), (k0, n0))
        worse += bad
        rows.append({"replaced": old["number"], "by": new["number"], "fresh": [k, n],
                     "replaced_fresh": [k0, n0], "worse": bad})  # fmt: skip
    return worse, rows


def run(
    tasks: Sequence[str],
    seconds: float,
    *,
    min_new_pairs: int,
    eval_trials: int,
    check_trials: int,
    seed: int,
    workdir: Path,
) -> dict[str, Any]:
    db_url = f"sqlite:///{workdir / 'crowd.db'}"
    env = {
        "SECRET_KEY": secrets.token_urlsafe(32),
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
        "RGAME_SESSIONS_PER_GUEST": "none",
        "RGAME_SESSION_CAPACITY": "{}",
        "RGAME_CROWD_TRAINER": "true",
        "RGAME_CROWD_SCOPES": json.dumps([f"aibo/{t}" for t in tasks]),
        "RGAME_CROWD_MIN_NEW_PAIRS": str(min_new_pairs),
        "RGAME_CROWD_REBUILD_MINUTES": "0.5",
        "RGAME_CROWD_POLL_SECONDS": "2",
        "RGAME_CROWD_EVAL_TRIALS": str(eval_trials),
        "RGAME_CROWD_SEED": str(seed),
    }
    lifetime = len(tasks) * (seconds + 1800) + 600
    out: dict[str, Any] = {"tasks": {}}
    t0 = time.perf_counter()
    with local_server(db_url, workdir / "server.log", env=env, lifetime_s=lifetime) as server:
        token = _login(server.base)
        for task in tasks:
            watcher = Watcher(server.base, token, task)
            watcher.start()
            print(f"{task}: {len(CROWD)} bots for {seconds:g} s", file=sys.stderr, flush=True)
            results = asyncio.run(_crowd(server.base, task, seconds, seed))
            frames = sum(r.ticks for r in results)
            errors = sum(sum(r.errors.values()) for r in results)
            print(f"{task}: bots done, {frames} frames, {errors} errors", file=sys.stderr)
            deadline = time.monotonic() + 1800
            while not _caught_up(db_url, watcher.versions(), task):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{task}: the trainer did not catch up in 30 min")
                time.sleep(2.0)
            watcher.stop.set()
            watcher.join()
            watcher.report()
            versions = watcher.versions()
            current = next((v for v in versions if v["current"]), None)
            worse, checks = _check_promotions(db_url, task, versions, check_trials)
            curve = _get(server.base, f"/api/crowd/aibo/{task}/curve", token)
            out["tasks"][task] = {
                "bot_frames": frames,
                "bot_errors": errors,
                "versions": len(versions),
                "current": None if current is None else current["number"],
                "success_rate": None if current is None else current["field_test"]["success_rate"],
                "hcc_rate": None if current is None else current["field_test"]["hcc_rate"],
                "over_hcc": None if current is None else current["field_test"]["learned_over_hcc"],
                "worse_promoted": worse,
                "promotion_checks": checks,
                "curve": curve["points"],
            }  # fmt: skip
    tasks_out = out["tasks"]
    out.update(
        {
            "ugs_over_hcc": tasks_out.get("ugs", {}).get("over_hcc"),
            "goalie_over_hcc": tasks_out.get("goalie", {}).get("over_hcc"),
            "versions": sum(t["versions"] for t in tasks_out.values()),
            "worse_promoted": sum(t["worse_promoted"] for t in tasks_out.values()),
            "export_rows_per_s": None,
            "export_rss_mb": None,
            "seconds": seconds,
            "wall_seconds": round(time.perf_counter() - t0, 1),
        }
    )
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    """The learning curves: each version's field-test rate and learned / HCC against the
    demonstrated pairs it learned from (promoted versions filled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(result["tasks"])
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        pts = [p for p in result["tasks"][task]["curve"] if p["success_rate"] is not None]
        x = [p["pairs_total"] for p in pts]
        ax.plot(x, [p["success_rate"] for p in pts], "-", color="tab:blue", label="field test")
        for p in pts:
            ax.plot(p["pairs_total"], p["success_rate"], "o", color="tab:blue",
                    fillstyle="full" if p["status"] == "promoted" else "none")  # fmt: skip
        ax.plot([], [], "o", color="tab:blue", label="promoted")
        ax.plot([], [], "o", color="tab:blue", fillstyle="none", label="refused by the gate")
        if pts and pts[0]["hcc_rate"] is not None:
            ax.axhline(pts[0]["hcc_rate"], color="gray", ls="--", label="HCC")
        ax.set_title(f"{task}: crowd policy versions")
        ax.set_xlabel("demonstrated pairs")
        ax.set_ylabel("success rate (13 locations)")
        ax.set_ylim(0, 1.05)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.crowd",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--tasks", nargs="+", default=["ugs", "goalie"], choices=["ugs", "goalie"])
    ap.add_argument("--seconds", type=float, default=120.0, help="of crowd play per task")
    ap.add_argument("--min-new-pairs", type=int, default=1500, help="pairs between rebuilds")
    ap.add_argument("--eval-trials", type=int, default=1, help="gate field test per location")
    ap.add_argument("--check-trials", type=int, default=1, help="fresh re-test per location")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--db-dir", default=None, help="keep the run's database here")
    ap.add_argument("--plot", default=None, help="write the learning curves (PNG)")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.min_new_pairs < 1:
        ap.error("--seconds and --min-new-pairs must be positive")
    with tempfile.TemporaryDirectory(prefix="rgame-bench-crowd-") as tmp:
        workdir = Path(args.db_dir) if args.db_dir else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        result = run(
            args.tasks,
            args.seconds,
            min_new_pairs=args.min_new_pairs,
            eval_trials=args.eval_trials,
            check_trials=args.check_trials,
            seed=args.seed,
            workdir=workdir,
        )
    for task, t in result["tasks"].items():
        print(
            f"{task}: {t['versions']} versions, current v{t['current']} rate {t['success_rate']}"
            f" / HCC {t['hcc_rate']} = {t['over_hcc']}; worse promoted {t['worse_promoted']}"
        )
    if args.plot:
        plot(result, Path(args.plot))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
