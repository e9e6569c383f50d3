"""Throughput of the batched sample writer (``backend.storage.writer``).

Run ``python -m bench.sample_writer [--url URL] [--rows N] [--json]``. Against a database
migrated to head (default: a fresh SQLite file in a temp directory; ``--url`` for any other,
e.g. PostgreSQL) it measures, in the same run:

* ``encode`` — ``encode_row`` alone (the CPU cost of ``add`` on the event loop);
* ``unbatched`` — the baseline: one transaction per tick (``flush`` after every ``add``,
  SQLAlchemy Core INSERT);
* ``core batched`` — the writer's previous path: SQLAlchemy Core executemany of dicts, one
  transaction per ``--batch-size`` rows (default 1024);
* ``batched`` — the writer's default path for the database (``sqlite``: the driver's
  executemany of a prepared INSERT; ``copy``: PostgreSQL COPY into a staging table), same
  batch size, ``add`` and ``flush`` on one thread;
* ``sustained`` — the service's arrangement: ``add`` on this thread, flushes in a worker
  thread whenever due, until every row is written.

It prints rows per second, the ratios to unbatched and to core, and how many 30 Hz sessions
one writer keeps up with; with ``--json`` one JSON object as the last line::

    {"backend", "method", "rows", "batch_size", "encode_rows_per_s",
     "unbatched_rows_per_s", "core_batched_rows_per_s", "batched_rows_per_s",
     "batched_vs_unbatched", "batched_vs_core", "sustained_rows_per_s", "sessions_at_30hz"}
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from alembic import command
from alembic.config import Config
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.sim.platform import TICK_HZ
from backend.storage.models import PlaySession
from backend.storage.writer import SampleWriter, encode_row

REPO = Path(__file__).resolve().parents[1]


def _samples(n: int, seed: int = 0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    return [
        Sample(
            tick=t,
            episode=0,
            nominal_time=t / TICK_HZ,
            wall_time=time.time(),
            perception=rng.uniform(-2, 1, 24),
            demonstrator_action=rng.uniform(-1, 1, 10),
            demonstrator_frame=t - 2,
            learner_action=rng.uniform(-1, 1, 10),
            learner_confidence=float(rng.random()),
            source=Source.DEMONSTRATOR,
            confidence=1.0,
            intervention=False,
            demonstration_requested=False,
            applied_action=rng.uniform(-1, 1, 10),
            learned=True,
            sim_version="1",
            sim_state=None,
            info={"tick": t, "events": []},
        )
        for t in range(n)
    ]


def _new_session(engine: Engine) -> int:
    with Session(engine) as db:
        s = PlaySession(platform="aibo_soccer", learner_kind="roger")
        db.add(s)
        db.commit()
        return s.id


def _rate(engine: Engine, samples: list[Sample], **writer: Any) -> float:
    """Rows/s of add + flush-when-due + close for ``samples`` into a fresh session."""
    sid = _new_session(engine)
    w = SampleWriter(engine, **writer)
    t0 = time.perf_counter()
    for s in samples:
        if w.add(s, session_id=sid):
            w.flush()
    w.close()
    return len(samples) / (time.perf_counter() - t0)


def _sustained(engine: Engine, samples: list[Sample], **writer: Any) -> float:
    """Rows/s as the service runs it: ``add`` on this thread, flushes in a worker thread
    whenever due (the registry's database thread), until every row is written."""
    sid = _new_session(engine)
    w = SampleWriter(engine, **writer)
    done = threading.Event()

    def flusher() -> None:
        while not done.is_set():
            if w.due():
                w.flush()
            else:
                done.wait(0.001)

    t = threading.Thread(target=flusher)
    t0 = time.perf_counter()
    t.start()
    for s in samples:
        w.add(s, session_id=sid)
    done.set()
    t.join()
    w.close()
    return len(samples) / (time.perf_counter() - t0)


def measure(url: str, rows: int, batch_size: int = 1024) -> dict[str, Any]:
    """Every figure of the module docstring for the database at ``url`` (migrated here)."""
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    try:
        samples = _samples(rows)
        t0 = time.perf_counter()
        for s in samples:
            encode_row(s, 1)
        encode = rows / (time.perf_counter() - t0)
        n_base = max(rows // 20, 50)
        unbatched = _rate(engine, samples[:n_base], batch_size=1, method="core")
        core = _rate(engine, samples, batch_size=batch_size, method="core")
        fast = _rate(engine, samples, batch_size=batch_size)
        sustained = _sustained(engine, samples, batch_size=batch_size)
        method = SampleWriter(engine).method
    finally:
        engine.dispose()
    return {
        "backend": engine.dialect.name,
        "method": method,
        "rows": rows,
        "batch_size": batch_size,
        "encode_rows_per_s": encode,
        "unbatched_rows_per_s": unbatched,
        "core_batched_rows_per_s": core,
        "batched_rows_per_s": fast,
        "batched_vs_unbatched": fast / unbatched,
        "batched_vs_core": fast / core,
        "sustained_rows_per_s": sustained,
        "sessions_at_30hz": fast / TICK_HZ,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.sample_writer", description=__doc__)
    parser.add_argument("--url", help="database URL (default: a temp SQLite file)")
    parser.add_argument("--rows", type=int, default=20_000)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    if args.rows < 1 or args.batch_size < 1:
        parser.error("--rows and --batch-size must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args.url or f"sqlite:///{Path(tmp) / 'bench.db'}", args.rows, args.batch_size)
    b = r["batch_size"]
    print(f"backend: {r['backend']} ({r['method']}), {r['rows']} rows")
    print(f"encode only          {r['encode_rows_per_s']:>10.0f} rows/s")
    print(f"unbatched (core)     {r['unbatched_rows_per_s']:>10.0f} rows/s   1.00")
    print(
        f"batched core ({b:>4})  {r['core_batched_rows_per_s']:>10.0f} rows/s   "
        f"{r['core_batched_rows_per_s'] / r['unbatched_rows_per_s']:.1f}x"
    )
    print(
        f"batched {r['method']:<6} ({b:>4}) {r['batched_rows_per_s']:>9.0f} rows/s   "
        f"{r['batched_vs_unbatched']:.1f}x   ({r['batched_vs_core']:.2f}x core)   "
        f"= {r['sessions_at_30hz']:.0f} sessions at 30 Hz"
    )
    print(f"sustained (flush thread) {r['sustained_rows_per_s']:>7.0f} rows/s")
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
