"""The crowd teaches one robot, end to end: ``python -m bench.crowd [--tasks ugs goalie]
[--trials 4] [--trial-seconds 40] [--min-new-pairs 1500] [--eval-trials 1]
[--check-trials 1] [--plot docs/img/crowd_curve.png] [--json]``.

A real server (``uvicorn backend.main:app`` through :mod:`backend.local_server`, SQLite in a
temporary directory) runs with its crowd trainer on (``RGAME_CROWD_TRAINER=true``: the
worker process of :mod:`backend.crowd.process`, filtered mode, threshold 0.5; study scopes
only). Per task, in turn, the admin creates and opens one study over REST (the task, one
condition that starts from the study's crowd policy, ``--trials`` trials of
``--trial-seconds`` from random start locations, no practice) and a crowd of six headless
participants (:mod:`backend.study_bots`, public API only) goes through it at once: four
``diligent`` (the task's hand-coded controller) and two ``unreliable`` (the same, but 40 %
of their 3-s segments demonstrated with a wrong, held action). Meanwhile the trainer
rebuilds the study's crowd policy every ``--min-new-pairs`` demonstrated pairs, field-tests
each version (13 locations × ``--eval-trials``, seed 0) and promotes it through the gate;
later trials start from the newest promoted version. The bench prints each version's rate
as it is decided (``GET /api/crowd/study/<id>/versions``) and, after the participants are
done, waits for a version that has learned from every pair.

``worse_promoted``: every promotion (version ``k`` replacing the current ``j``) is checked
on fresh trials (seed 1000, 13 × ``--check-trials``, in this process): it counts when
``k`` scored below ``j`` there beyond the noise of both measurements (one-sided
two-proportion z-test at 5 %, :func:`backend.crowd.gate.worse_beyond_noise`) — a promotion
that was worse on trials the gate never saw.

The export figures come from :mod:`bench.study_export`: a synthetic study of
``--export-rows`` logged ticks (1 M; 0 skips it) exported as a LeRobotDataset, then as one
Parquet and one CSV file, each by a fresh process: its rows per second and its resident
memory's growth (``export_rows_per_s`` / ``export_rss_mb``: the LeRobot export's;
``export_parquet_rows_per_s``, ``export_csv_rows_per_s``; all in ``export.formats``).

With ``--json`` the last line is ``{"ugs_over_hcc", "goalie_over_hcc", "versions",
"worse_promoted", "export_rows_per_s", "export_rss_mb", ...}``: the current crowd policy's
field-test rate over the HCC's on the same trials per task (null for a task not run), the
versions built, promotions found worse, and the export's figures. ``--plot`` draws the
learning curves (rate against pairs).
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
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from backend.crowd.evaluation import FieldTestPlan, field_test
from backend.crowd.gate import worse_beyond_noise
from backend.crowd.scope import StudyScope
from backend.local_server import local_server
from backend.sessions.snapshot import learner_from_bytes
from backend.storage.models import Policy, SampleRecord
from backend.study_bots import StudyBotConfig, run_participants
from bench import study_export

ADMIN = ("admin", "bench-admin-password")


PROFILES = ("diligent",) * 4 + ("unreliable",) * 2
"""Four reliable participants and two unreliable ones (``backend/study_bots.py``)."""


def _post(base: str, path: str, body: Any, token: str) -> Any:
    req = urllib.request.Request(
        base + path,
        json.dumps(body).encode(),
        {"Content-Type": "application/json", "Authorization": f"Bearer {token}"},
    )
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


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


def open_study(base: str, token: str, task: str, trials: int, trial_seconds: float) -> dict:
    """Create and open the task's study (module docstring); its JSON."""
    study = _post(
        base,
        "/api/studies",
        {
            "slug": f"crowd-{task}",
            "title": f"Teach the robot dog together ({task})",
            "platform": "aibo",
            "task": task,
            "trials_per_participant": trials,
            "trial_seconds": trial_seconds,
            "extra_trials": 0,
            "practice": False,
            "locations": {"scheme": "random", "seed": 11},
            "consent_md": "I agree to take part.",
            "instructions_md": "Show the robot what to do.",
            "completion_codes": {"completed": "CROWD"},
            "conditions": [
                {
                    "name": "crowd",
                    "learner_kind": "sogp",
                    "learner_params": {"w": 0.2},
                    "start_policy": "crowd",
                },
            ],
            "target_per_condition": 100,
            "min_active_share": 0.1,
        },
        token,
    )
    return _post(base, f"/api/studies/{study['id']}/state", {"state": "open"}, token)


class Watcher(threading.Thread):
    """Prints each version of a scope as the trainer decides it."""

    def __init__(self, base: str, token: str, task: str, scope: str) -> None:
        super().__init__(daemon=True)
        self.base, self.token, self.task, self.scope = base, token, task, scope
        self.stop = threading.Event()
        self.seen: set[int] = set()
        self.t0 = time.monotonic()

    def versions(self) -> list[dict[str, Any]]:
        return _get(self.base, f"/api/crowd/{self.scope}/versions", self.token)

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


def _caught_up(db_url: str, versions: list[dict[str, Any]], study_id: int) -> bool:
    """Whether a decided version has learned from every stored row of the study."""
    engine = create_engine(db_url)
    try:
        with Session(engine) as db:
            newest = db.scalar(
                select(func.max(SampleRecord.id)).where(
                    SampleRecord.session_id.in_(StudyScope(study_id, "aibo", None).sessions())
                )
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
    trials: int,
    trial_seconds: float,
    *,
    min_new_pairs: int,
    eval_trials: int,
    check_trials: int,
    seed: int,
    workdir: Path,
    export_rows: int = 1_000_000,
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
        "RGAME_CROWD_SCOPES": "[]",  # the studies' scopes only
        "RGAME_CROWD_MIN_NEW_PAIRS": str(min_new_pairs),
        "RGAME_CROWD_REBUILD_MINUTES": "0.5",
        "RGAME_CROWD_POLL_SECONDS": "2",
        "RGAME_CROWD_EVAL_TRIALS": str(eval_trials),
        "RGAME_CROWD_SEED": str(seed),
    }
    lifetime = len(tasks) * (trials * trial_seconds + 2400) + 600
    out: dict[str, Any] = {"tasks": {}}
    t0 = time.perf_counter()
    with local_server(db_url, workdir / "server.log", env=env, lifetime_s=lifetime) as server:
        token = _login(server.base)
        for task in tasks:
            study = open_study(server.base, token, task, trials, trial_seconds)
            scope = f"study/{study['id']}"
            watcher = Watcher(server.base, token, task, scope)
            watcher.start()
            print(
                f"{task}: study {study['slug']}, {len(PROFILES)} participants, {trials} trials "
                f"of {trial_seconds:g} s",
                file=sys.stderr,
                flush=True,
            )
            cfg = StudyBotConfig(url=server.base, slug=study["slug"], profiles=PROFILES, seed=seed)
            summary = asyncio.run(run_participants(cfg, len(PROFILES)))
            frames = sum(r.frames for r in summary.results)
            errors = summary.errors
            print(
                f"{task}: participants done ({summary.completed} completed), {frames} frames, "
                f"{errors} errors {summary.error_codes or ''}",
                file=sys.stderr,
            )
            deadline = time.monotonic() + 1800
            while not _caught_up(db_url, watcher.versions(), study["id"]):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{task}: the trainer did not catch up in 30 min")
                time.sleep(2.0)
            watcher.stop.set()
            watcher.join()
            watcher.report()
            versions = watcher.versions()
            current = next((v for v in versions if v["current"]), None)
            worse, checks = _check_promotions(db_url, task, versions, check_trials)
            curve = _get(server.base, f"/api/crowd/{scope}/curve", token)
            out["tasks"][task] = {
                "scope": scope,
                "participants": summary.participants,
                "completed": summary.completed,
                "frames": frames,
                "errors": errors,
                "versions": len(versions),
                "current": None if current is None else current["number"],
                "success_rate": None if current is None else current["field_test"]["success_rate"],
                "hcc_rate": None if current is None else current["field_test"]["hcc_rate"],
                "over_hcc": None if current is None else current["field_test"]["learned_over_hcc"],
                "worse_promoted": worse,
                "promotion_checks": checks,
                "curve": curve["points"],
            }  # fmt: skip
    export = None
    if export_rows:
        print(f"export: a study of {export_rows} ticks", file=sys.stderr, flush=True)
        export = study_export.measure(export_rows, 20, workdir, study_export.FORMATS)
    tasks_out = out["tasks"]
    out.update(
        {
            "ugs_over_hcc": tasks_out.get("ugs", {}).get("over_hcc"),
            "goalie_over_hcc": tasks_out.get("goalie", {}).get("over_hcc"),
            "versions": sum(t["versions"] for t in tasks_out.values()),
            "worse_promoted": sum(t["worse_promoted"] for t in tasks_out.values()),
            "export_rows_per_s": None if export is None else export["export_rows_per_s"],
            "export_rss_mb": None if export is None else export["export_rss_mb"],
            # the flat tables of the same study (backend/studies/table_export.py)
            "export_parquet_rows_per_s": None
            if export is None
            else export["formats"]["parquet"]["rows_per_s"],
            "export_csv_rows_per_s": None
            if export is None
            else export["formats"]["csv"]["rows_per_s"],
            "export": export,
            "trials": trials,
            "trial_seconds": trial_seconds,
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
        ax.legend(loc="lower center", fontsize=8)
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
    ap.add_argument("--trials", type=int, default=4, help="per participant")
    ap.add_argument("--trial-seconds", type=float, default=40.0, help="length of a trial")
    ap.add_argument("--min-new-pairs", type=int, default=1500, help="pairs between rebuilds")
    ap.add_argument("--eval-trials", type=int, default=1, help="gate field test per location")
    ap.add_argument("--check-trials", type=int, default=1, help="fresh re-test per location")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--export-rows", type=int, default=1_000_000, help="0: no export figures")
    ap.add_argument("--db-dir", default=None, help="keep the run's database here")
    ap.add_argument("--plot", default=None, help="write the learning curves (PNG)")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.trial_seconds < 1 or args.min_new_pairs < 1:
        ap.error("--trials, --trial-seconds and --min-new-pairs must be positive")
    with tempfile.TemporaryDirectory(prefix="rgame-bench-crowd-") as tmp:
        workdir = Path(args.db_dir) if args.db_dir else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        result = run(
            args.tasks,
            args.trials,
            args.trial_seconds,
            min_new_pairs=args.min_new_pairs,
            eval_trials=args.eval_trials,
            check_trials=args.check_trials,
            seed=args.seed,
            workdir=workdir,
            export_rows=args.export_rows,
        )
    for task, t in result["tasks"].items():
        print(
            f"{task}: {t['versions']} versions, current v{t['current']} rate {t['success_rate']}"
            f" / HCC {t['hcc_rate']} = {t['over_hcc']}; worse promoted {t['worse_promoted']}"
        )
    if args.plot:
        plot(result, Path(args.plot))
    if result["export"] is not None:
        e = result["export"]
        for fmt, f in e["formats"].items():
            rate, rss = f["rows_per_s"], f["rss_mb"]
            print(f"export {fmt}: {f['rows']} rows, {rate} rows/s, RSS +{rss} MB")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
