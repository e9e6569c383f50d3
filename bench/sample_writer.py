"""Throughput of the batched sample writer (``backend.storage.writer``).

Run ``python -m bench.sample_writer [--url URL] [--rows N] [--json]``. Against a database
migrated to head (default: a fresh SQLite file in a temp directory; ``--url`` for any other,
e.g. PostgreSQL) it measures, in the same run:

* ``encode`` — ``sample_row`` alone (the CPU cost of ``add`` on the event loop);
* ``unbatched`` — the baseline: one transaction per tick (``flush`` after every ``add``);
* ``batched`` — ``add`` + ``flush`` when due with the default batch size (256).

It prints rows per second, the batched/unbatched ratio and how many 30 Hz sessions one
writer thread keeps up with; with ``--json`` one JSON object as the last line::

    {"backend": ..., "rows": N, "encode_rows_per_s": ..., "unbatched_rows_per_s": ...,
     "batched_rows_per_s": ..., "batched_vs_unbatched": ..., "sessions_at_30hz": ...}
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from alembic import command
from alembic.config import Config
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.sim.platform import TICK_HZ
from backend.storage.models import PlaySession
from backend.storage.writer import SampleWriter, sample_row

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


def measure(url: str, rows: int) -> dict[str, float | int | str]:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    try:
        samples = _samples(rows)
        t0 = time.perf_counter()
        for s in samples:
            sample_row(s, 1)
        encode = rows / (time.perf_counter() - t0)

        n_base = max(rows // 20, 50)
        sid = _new_session(engine)
        w = SampleWriter(engine, batch_size=1)
        t0 = time.perf_counter()
        for s in samples[:n_base]:
            w.add(s, session_id=sid)
            w.flush()
        unbatched = n_base / (time.perf_counter() - t0)

        sid = _new_session(engine)
        w = SampleWriter(engine)
        t0 = time.perf_counter()
        for s in samples:
            if w.add(s, session_id=sid):
                w.flush()
        w.close()
        batched = rows / (time.perf_counter() - t0)
    finally:
        engine.dispose()
    return {
        "backend": engine.dialect.name,
        "rows": rows,
        "encode_rows_per_s": encode,
        "unbatched_rows_per_s": unbatched,
        "batched_rows_per_s": batched,
        "batched_vs_unbatched": batched / unbatched,
        "sessions_at_30hz": batched / TICK_HZ,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.sample_writer", description=__doc__)
    parser.add_argument("--url", help="database URL (default: a temp SQLite file)")
    parser.add_argument("--rows", type=int, default=20_000)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args.url or f"sqlite:///{Path(tmp) / 'bench.db'}", args.rows)
    print(f"backend: {r['backend']}, {r['rows']} rows")
    print(f"encode only      {r['encode_rows_per_s']:>10.0f} rows/s")
    print(f"unbatched        {r['unbatched_rows_per_s']:>10.0f} rows/s   1.00")
    print(
        f"batched (256)    {r['batched_rows_per_s']:>10.0f} rows/s   "
        f"{r['batched_vs_unbatched']:.1f}x   = {r['sessions_at_30hz']:.0f} sessions at 30 Hz"
    )
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
