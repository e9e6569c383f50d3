"""Two app replicas behind nginx against one replica served directly, on one PostgreSQL:
``python -m bench.scaleout [--sessions N] [--seconds S] [--learner sogp] [--json]``.

A throw-away PostgreSQL server (``tests/db_servers.py``) is migrated to head (``samples``
partitioned by month). Baseline: one ``uvicorn`` replica, the bots (:mod:`backend.bots`,
AIBO + UGS, in this process) connected to it directly. Then two replicas (``r1``, ``r2``)
behind the real nginx with ``deploy/nginx.conf`` (:mod:`bench.nginx_proxy`) and the same
bots through the proxy. Both runs report frames received per second, the bots' action lag
(frame received → ack) p50/p99 and errors; the proxied run also how the sessions spread
over the replicas and how many session requests nginx sent elsewhere than the session's
replica (its access log: ``misrouted``, must be 0). Last, the stored per-tick log: the
bots' rows are copied (ticks shifted) up to ``--grow-to`` rows, then bytes per row on disk
(``pg_total_relation_size`` of every partition — heap, TOAST, indexes — over the row
count, after VACUUM), heap bytes per row (``avg(pg_column_size)``) and the Parquet export's
bytes per row (``GET /api/sessions/{id}/samples.parquet`` of the proxied sessions, through
the proxy: what an archived month would take).

The bots, the replicas, nginx and PostgreSQL share the machine, so the proxied run has the
same cores as the direct one: the ratio is the proxy's overhead, not a speed-up.
With ``--json`` the last line is one object: ``{"sessions", "seconds", "direct",
"proxied", "ratio_fps", "ratio_lag_p50", "per_replica", "misrouted", "played_rows", "rows",
"bytes_per_row", "heap_bytes_per_row", "parquet_bytes_per_row", "load"}``.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import re
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import create_engine, text

from backend.bots import BotConfig, run_bots
from backend.local_server import local_server
from backend.storage.writer import COLUMNS
from bench.nginx_proxy import nginx_proxy

REPO = Path(__file__).resolve().parents[1]
SECRET = "bench-secret-key-0123456789abcdef"


def _db_servers() -> Any:
    spec = importlib.util.spec_from_file_location("db_servers", REPO / "tests" / "db_servers.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _migrate(url: str) -> str:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    command.upgrade(cfg, "head")
    return url


def _run(url: str, cfg: BotConfig, n: int) -> dict[str, Any]:
    t0 = time.monotonic()
    s = asyncio.run(run_bots(cfg, n))
    wall = time.monotonic() - t0
    return {
        **s.to_json(),
        "frames_per_s": round(s.ticks / cfg.seconds, 1),
        "wall_s": round(wall, 1),
        "session_ids": [r.session_id for r in s.results],
        "tokens": [r.token for r in s.results],
    }


def _parquet_bytes(base: str, sids: list[str], tokens: list[str]) -> int:
    """Bytes of the sessions' Parquet exports (GET /api/sessions/{id}/samples.parquet)."""
    total = 0
    for sid, tok in zip(sids, tokens, strict=True):
        req = urllib.request.Request(f"{base}/api/sessions/{sid}/samples.parquet")
        req.add_header("Authorization", f"Bearer {tok}")
        with urllib.request.urlopen(req, timeout=60) as r:
            total += len(r.read())
    return total


def _misrouted(access_log: str, addr: dict[str, str], sids: list[str]) -> int:
    bad = 0
    for m in re.finditer(r'"\w+ (\S+) HTTP/[\d.]+" \d+ .* up=(\S+)', access_log):
        path, up = m.group(1), m.group(2)
        for sid in sids:
            if sid and sid in path and up != addr[sid.split("-")[0]]:
                bad += 1
    return bad


def _storage(url: str, grow_to: int) -> dict[str, Any]:
    """Rows and bytes per row of the per-tick log. The bots' rows are copied (ticks shifted,
    same content) until the table holds ``grow_to`` rows, so the per-partition fixed
    overhead (empty index pages) does not dominate the figure."""
    eng = create_engine(url)
    try:
        with eng.begin() as c:
            played = c.execute(text("SELECT count(*) FROM samples")).scalar_one()
            if played:
                copies = max(0, -(-grow_to // played) - 1)
                cols = ", ".join(COLUMNS).replace(
                    "tick,", f"tick + CAST(:k AS bigint) * {10**9},", 1
                )
                for k in range(1, copies + 1):
                    c.execute(
                        text(
                            f"INSERT INTO samples ({', '.join(COLUMNS)}) SELECT {cols} "
                            "FROM samples WHERE tick < :lim"
                        ),
                        {"k": k, "lim": 10**9},
                    )
        with eng.connect().execution_options(isolation_level="AUTOCOMMIT") as c:
            c.execute(text("VACUUM ANALYZE samples"))
            rows = c.execute(text("SELECT count(*) FROM samples")).scalar_one()
            disk = c.execute(
                text(
                    "SELECT coalesce(sum(pg_total_relation_size(i.inhrelid)), 0) FROM pg_inherits "
                    "i WHERE i.inhparent = 'samples'::regclass"
                )
            ).scalar_one()
            heap = c.execute(text("SELECT avg(pg_column_size(s.*)) FROM samples s")).scalar()
    finally:
        eng.dispose()
    return {
        "played_rows": int(played),
        "rows": int(rows),
        "bytes_per_row": round(float(disk) / rows, 1) if rows else None,
        "heap_bytes_per_row": round(float(heap), 1) if heap is not None else None,
    }


def _per_row(url: str, sids: list[str], nbytes: int) -> float | None:
    eng = create_engine(url)
    try:
        with eng.connect() as c:
            n = c.execute(
                text(
                    "SELECT count(*) FROM samples s JOIN sessions p ON p.id = s.session_id "
                    "WHERE p.public_id = ANY(:ids) AND s.tick < :lim"
                ),
                {"ids": sids, "lim": 10**9},
            ).scalar_one()
    finally:
        eng.dispose()
    return round(nbytes / n, 1) if n else None


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.scaleout", description=__doc__)
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--learner", default="sogp")
    ap.add_argument("--grow-to", type=int, default=100_000, help="rows for the size figure")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    db_servers = _db_servers()
    env = {"SECRET_KEY": SECRET, "RGAME_LEARNER_KIND": args.learner}
    bots = {"controller": "ugs", "seconds": args.seconds, "learner": args.learner}
    with (
        db_servers.running_postgres() as pg,
        tempfile.TemporaryDirectory(prefix="rgame-scaleout-") as tmp_s,
    ):
        tmp = Path(tmp_s)
        url = _migrate(pg.create_database("rgame_scaleout"))
        with local_server(url, tmp / "direct.log", env={**env, "RGAME_REPLICA_ID": "r1"}) as one:
            direct = _run(url, BotConfig(url=one.base, **bots), args.sessions)
        shown = {k: v for k, v in direct.items() if k not in ("session_ids", "tokens")}
        print(f"direct   {json.dumps(shown)}")
        with (
            local_server(url, tmp / "r1.log", env={**env, "RGAME_REPLICA_ID": "r1"}) as r1,
            local_server(url, tmp / "r2.log", env={**env, "RGAME_REPLICA_ID": "r2"}) as r2,
        ):
            addr = {"r1": r1.base.removeprefix("http://"), "r2": r2.base.removeprefix("http://")}
            with nginx_proxy(list(addr.items()), tmp / "nginx") as proxy:
                proxied = _run(url, BotConfig(url=proxy.base, **bots), args.sessions)
                # through the proxy too: the export is routed to the session's replica
                parquet = _parquet_bytes(proxy.base, proxied["session_ids"], proxied["tokens"])
            log = proxy.log.read_text()
        shown = {k: v for k, v in proxied.items() if k not in ("session_ids", "tokens")}
        print(f"proxied  {json.dumps(shown)}")
        sids = proxied.pop("session_ids")
        for run in (direct, proxied):
            run.pop("tokens")
        direct.pop("session_ids")
        per_replica = {r: sum(1 for s in sids if s and s.startswith(f"{r}-")) for r in addr}
        store = _storage(url, args.grow_to)
        store["parquet_bytes_per_row"] = _per_row(url, sids, parquet)
    out = {
        "sessions": args.sessions,
        "seconds": args.seconds,
        "direct": direct,
        "proxied": proxied,
        "ratio_fps": round(proxied["frames_per_s"] / max(direct["frames_per_s"], 1e-9), 3),
        "ratio_lag_p50": (
            round(proxied["lag_p50_ms"] / direct["lag_p50_ms"], 3)
            if proxied["lag_p50_ms"] and direct["lag_p50_ms"]
            else None
        ),
        "per_replica": per_replica,
        "misrouted": _misrouted(log, addr, sids),
        **store,
        "load": round(os.getloadavg()[0], 2),
    }
    print(
        f"frames/s direct {direct['frames_per_s']} proxied {proxied['frames_per_s']} "
        f"(x{out['ratio_fps']}); lag p50 {direct['lag_p50_ms']} -> {proxied['lag_p50_ms']} ms; "
        f"sessions per replica {per_replica}; misrouted {out['misrouted']}; "
        f"{store['played_rows']} rows played, {store['rows']} rows: "
        f"{store['bytes_per_row']} B/row on disk, "
        f"{store['heap_bytes_per_row']} B/row heap, {store['parquet_bytes_per_row']} B/row "
        f"as Parquet; load {out['load']}"
    )
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
