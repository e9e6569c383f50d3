"""The study export's speed and memory: ``python -m bench.study_export [--rows 1000000]
[--participants 20] [--formats lerobot,parquet,csv] [--json]``.

A SQLite database in a temporary directory gets one AIBO study with ``--participants``
participants, five trials each, one episode per trial, ``--rows`` logged ticks in all
(random perceptions and actions; every tick's columns as the service logs them), written
straight into ``samples`` with the driver's ``executemany``. Then, per format, a fresh
process exports it (``lerobot``: :func:`backend.studies.dataset.write_study_lerobot`;
``parquet`` / ``csv``: :func:`backend.studies.table_export.write_study_table`) and reports
its rows per second and its resident memory's growth: the peak (``ru_maxrss``) minus the
resident size just before the export started, after the imports.

With ``--json`` the last line is ``{"rows", "seconds", "export_rows_per_s",
"export_rss_mb", "bytes", "formats": {format: {"seconds", "rows_per_s", "rss_mb",
"bytes"}}}``; the top-level figures are the first format's (the LeRobot export's unless
``--formats`` says otherwise).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.models import (
    VECTOR_DTYPE,
    Episode,
    Participant,
    ParticipantTrial,
    PlaySession,
    Study,
    StudyCondition,
    StudyState,
    User,
)

REPO = Path(__file__).resolve().parents[1]
TRIALS = 5
FORMATS = ("lerobot", "parquet", "csv")

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from backend.core.db import make_engine
from backend.studies.dataset import write_study_lerobot
from backend.studies.table_export import write_study_table

def rss_kb():
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0

url, study_id, root, fmt = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
engine = make_engine(url)
before = rss_kb()
t0 = time.perf_counter()
if fmt == "lerobot":
    info = write_study_lerobot(engine, study_id, root)
else:
    info = write_study_table(engine, study_id, Path(root) / f"frames.{fmt}", fmt)
seconds = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
size = sum(f.stat().st_size for f in Path(root).rglob("*") if f.is_file())
print(json.dumps({"rows": info["total_frames"], "seconds": seconds,
                  "rss_growth_kb": peak - before, "bytes": size}))
"""


def make_study(url: str, rows: int, participants: int, seed: int = 0) -> int:
    """The synthetic study (module docstring); its id."""
    engine = make_engine(url)
    rng = np.random.default_rng(seed)
    per_trial = rows // (participants * TRIALS)
    n_in, n_out = len(AIBO_PERCEPTION), len(AIBO_ACTUATION)
    info = json.dumps({"events": [], "score": 0})
    try:
        with Session(engine) as db, db.begin():
            s = Study(slug="export-bench", title="export", platform="aibo", task="ugs",
                      state=StudyState.CLOSED)  # fmt: skip
            s.conditions = [StudyCondition(name="arm", learner_kind="sogp")]
            db.add(s)
            db.flush()
            study_id, cond_id = s.id, s.conditions[0].id
        raw = engine.raw_connection()
        try:
            cur = raw.cursor()
            sql = (
                "INSERT INTO samples (session_id, episode_id, tick, frame_answered, nominal_time,"
                " wall_time, perception, demonstrator_action, learner_action,"
                " learner_confidence, source, confidence, intervention, applied_action,"
                " demonstration_requested, learned, sim_version, info)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
            )
            wall = 1.8e9
            for p in range(participants):
                with Session(engine) as db, db.begin():
                    u = User(username=f"bench-export-{p}")
                    db.add(u)
                    db.flush()
                    part = Participant(study_id=study_id, condition_id=cond_id, user_id=u.id)
                    db.add(part)
                    db.flush()
                    uid, pid = u.id, part.id
                for k in range(TRIALS):
                    with Session(engine) as db, db.begin():
                        sess = PlaySession(user_id=uid, platform="aibo", task="ugs",
                                           learner_kind="sogp")  # fmt: skip
                        db.add(sess)
                        db.flush()
                        ep = Episode(session_id=sess.id, number=0, start_tick=0)
                        db.add(ep)
                        db.flush()
                        trial = ParticipantTrial(
                            participant_id=pid, index=k + 1, session_id=sess.id,
                            trial_ticks=per_trial,
                        )  # fmt: skip
                        db.add(trial)
                        sid, eid = sess.id, ep.id
                    P = rng.uniform(-1, 1, (per_trial, n_in)).astype(VECTOR_DTYPE)
                    A = rng.uniform(-1, 1, (per_trial, n_out)).astype(VECTOR_DTYPE)
                    batch: list[tuple[Any, ...]] = []
                    for t in range(per_trial):
                        a = A[t].tobytes()
                        p_t = P[t].tobytes()
                        batch.append((sid, eid, t, t, t / 30, wall + t / 30, p_t, a, a, 0.5,
                                      "demonstrator", 1.0, 1, a, 1, 1, "bench", info))  # fmt: skip
                    cur.executemany(sql, batch)
                    raw.commit()
                    wall += per_trial / 30
        finally:
            raw.close()
        return study_id
    finally:
        engine.dispose()


def measure(
    rows: int, participants: int, workdir: Path, formats: tuple[str, ...] = ("lerobot",)
) -> dict[str, Any]:
    """Build the study once, export it in each format (module docstring)."""
    url = f"sqlite:///{workdir / 'export.db'}"
    from alembic import command
    from alembic.config import Config

    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url)
    command.upgrade(cfg, "head")
    t0 = time.perf_counter()
    study_id = make_study(url, rows, participants)
    build_s = time.perf_counter() - t0
    per: dict[str, dict[str, Any]] = {}
    for fmt in formats:
        root = workdir / f"out-{fmt}"
        r = subprocess.run(
            [sys.executable, "-c", CHILD, url, str(study_id), str(root), fmt],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        )
        got = json.loads(r.stdout.strip().splitlines()[-1])
        per[fmt] = {
            "rows": got["rows"],
            "seconds": round(got["seconds"], 2),
            "rows_per_s": round(got["rows"] / got["seconds"]),
            "rss_mb": round(got["rss_growth_kb"] / 1024, 1),
            "bytes": got["bytes"],
        }
        shutil.rmtree(root, ignore_errors=True)  # the next format's disk space
    first = per[formats[0]]
    return {
        "rows": first["rows"],
        "seconds": first["seconds"],
        "export_rows_per_s": first["rows_per_s"],
        "export_rss_mb": first["rss_mb"],
        "bytes": first["bytes"],
        "build_seconds": round(build_s, 1),
        "formats": per,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.study_export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--participants", type=int, default=20)
    ap.add_argument("--formats", default=",".join(FORMATS), help="comma-separated, in order")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.rows < args.participants * TRIALS or args.participants < 1:
        ap.error("--rows must give every trial at least one tick")
    formats = tuple(f for f in args.formats.split(",") if f)
    if not formats or any(f not in FORMATS for f in formats):
        ap.error(f"--formats: some of {','.join(FORMATS)}")
    with tempfile.TemporaryDirectory(prefix="rgame-bench-export-") as tmp:
        out = measure(args.rows, args.participants, Path(tmp), formats)
    print(f"study of {out['rows']} rows built in {out['build_seconds']} s")
    for fmt, f in out["formats"].items():
        print(
            f"{fmt}: {f['rows']} rows in {f['seconds']} s: {f['rows_per_s']} rows/s, "
            f"RSS +{f['rss_mb']} MB, {f['bytes'] / 1e6:.0f} MB on disk"
        )
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
