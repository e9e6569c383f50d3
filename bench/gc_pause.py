"""How long does a full garbage collection stall the server, with and without ``gc_freeze``?

Run ``python -m bench.gc_pause [--sessions N] [--rounds R] [--json]``. An app on a
throw-away SQLite database, in-process (``TestClient``, real lifespan), with ``N`` AIBO
sessions created (platform and learner built, as in a live server); then ``R`` full
collections (``gc.collect()``) are timed. CPython runs such a collection by itself from
time to time, on the thread that happens to allocate — in the server, usually the event
loop, so every session's tick waits for it. Measured twice in the same run: with the
setting off (the baseline: every start-up object is walked) and on (start-up objects in
the permanent generation). Prints the objects a collection walks, its median and max in
ms, and the ratio on / off; with ``--json`` one JSON object as the last line:
``{"sessions", "rounds", "off": {...}, "on": {...}, "median_ratio_on_off"}``.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from backend.core.config import RateLimit, Settings
from backend.main import create_app
from bench.session_ramp import migrate


def measure(freeze: bool, sessions: int, rounds: int) -> dict[str, Any]:
    loose = RateLimit(burst=10**6, per_minute=10**6)
    with tempfile.TemporaryDirectory() as d:
        settings = Settings(
            database_url=migrate(f"sqlite:///{Path(d) / 'bench.db'}"),
            secret_key="bench-key",
            gc_freeze=freeze,
            rate_limit_guest_ip=loose,
            session_capacity={},  # as many sessions as asked for
        )
        with TestClient(create_app(settings)) as c:
            for i in range(sessions):
                tok = c.post("/api/auth/guest").json()["access_token"]
                r = c.post(
                    "/api/sessions",
                    json={"platform": "aibo", "learner_kind": "sogp", "seed": i},
                    headers={"Authorization": f"Bearer {tok}"},
                )
                assert r.status_code == 201, r.text
            walked = len(gc.get_objects())
            ms = []
            for _ in range(rounds):
                t0 = time.perf_counter()
                gc.collect()
                ms.append((time.perf_counter() - t0) * 1000)
            return {
                "frozen_objects": gc.get_freeze_count(),
                "walked_objects": walked,
                "median_ms": round(float(np.median(ms)), 3),
                "max_ms": round(max(ms), 3),
            }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.gc_pause", description=__doc__)
    parser.add_argument("--sessions", type=int, default=8, help="AIBO sessions created")
    parser.add_argument("--rounds", type=int, default=9, help="full collections timed")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    out: dict[str, Any] = {"sessions": args.sessions, "rounds": args.rounds}
    out["off"] = measure(False, args.sessions, args.rounds)
    out["on"] = measure(True, args.sessions, args.rounds)
    out["median_ratio_on_off"] = round(out["on"]["median_ms"] / out["off"]["median_ms"], 4)
    print(f"{'gc_freeze':<10} {'frozen':>8} {'walked':>8} {'median ms':>10} {'max ms':>8}")
    for k in ("off", "on"):
        r = out[k]
        print(
            f"{k:<10} {r['frozen_objects']:>8} {r['walked_objects']:>8} "
            f"{r['median_ms']:>10.2f} {r['max_ms']:>8.2f}"
        )
    print(f"median on / off: {out['median_ratio_on_off']:.4f}")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
