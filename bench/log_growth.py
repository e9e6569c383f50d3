"""Logging throughput against the size of the ``samples`` table on PostgreSQL (partitioned
by month, production durability): is the cost per row flat as the log grows?

Run ``python -m bench.log_growth [--max-rows N] [--window N] [--json] [--plot PATH]``. A
throw-away PostgreSQL server with its default durability (``tests/db_servers.py``,
``durable=True``) is migrated to head; then at each table size of 0, 10⁵, 3·10⁵, 10⁶, 3·10⁶,
10⁷ … rows up to ``--max-rows`` (default 10⁷) the writer's sustained throughput is measured
as :mod:`bench.sample_writer` measures it (``add`` for interleaved sessions on one thread,
flushes in a worker thread at the registry's poll; ``--window`` rows, default 60 000, of 12
new sessions, best of ``--repeats`` windows), with the CPU it took per row here and in the
server. Between sizes the table is filled inside the server (a session's logged rows copied
to new sessions, through ``samples`` so its triggers and indexes do their work), then a
``CHECKPOINT``, so every window starts alike. All rows are this month's: they land in one
monthly partition, the live one, which is what grows in production.

Disk: ≈ 0.65 kB a row with its indexes, so 10⁸ rows (``--max-rows 100000000``, ≈ 12
minutes here) are ≈ 63 GB and the run needs ≈ 70 GB free; 3·10⁷ rows ≈ 19 GB. Both are far
beyond what the server caches (``shared_buffers`` 128 MB).

With ``--json`` the last line is one object: ``{"max_rows", "steps": [{"table_rows",
"samples_per_s", "client_cpu_us_per_row", "server_cpu_us_per_row", "table_mb",
"client_rss_mb", "load_1min"}, ...], "rate_last_vs_first", "server_cpu_last_vs_first",
"flat"}`` — ``flat``: the server's CPU per row at the largest size within 25 % of the
empty table's (the throughput itself moves with the machine's load, the CPU per row less).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, text

from backend.core.db import make_engine
from backend.storage.sample_batch import COLUMNS
from bench.sample_writer import (
    REPO,
    _new_sessions,
    _samples,
    _sustained,
    durable_postgres,
)

SIZES = (0, 100_000, 300_000, 1_000_000, 3_000_000, 10_000_000, 30_000_000, 100_000_000)
SESSIONS = 12
FLAT_WITHIN = 0.25


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _rows(engine: Engine) -> int:
    with engine.connect() as conn:
        return int(conn.execute(text("SELECT count(*) FROM samples")).scalar_one())


def _table_mb(engine: Engine) -> float:
    with engine.connect() as conn:
        b = conn.execute(
            text(
                "SELECT coalesce(sum(pg_total_relation_size(inhrelid)), 0) FROM pg_inherits "
                "WHERE inhparent = 'samples'::regclass"
            )
        ).scalar_one()
    return round(int(b) / 2**20, 1)


def _fill(engine: Engine, template: int, per_session: int, rows: int) -> None:
    """Add ``rows`` rows (rounded up to whole sessions): the ``template`` session's rows
    copied to new sessions, by the server, 100 sessions a statement."""
    cols = [c for c in COLUMNS if c != "session_id"]
    select_cols = ", ".join(f"t.{c}" for c in cols)
    sql = text(
        f"INSERT INTO samples (session_id, {', '.join(cols)}) "
        f"SELECT s.id, {select_cols} FROM unnest(CAST(:ids AS integer[])) AS s(id) "
        "CROSS JOIN (SELECT * FROM samples WHERE session_id = :tpl) AS t"
    )
    todo = -(-rows // per_session)
    while todo > 0:
        n = min(100, todo)
        ids = _new_sessions(engine, n)
        with engine.begin() as conn:
            conn.execute(sql, {"ids": ids, "tpl": template})
        todo -= n
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("CHECKPOINT"))


def run(max_rows: int, window: int, repeats: int) -> dict[str, Any]:
    """The figures of the module docstring."""
    per = max(1, window // SESSIONS)
    pool = _samples(per)
    steps = []
    with durable_postgres() as (new_database, server):
        url = new_database()
        cfg = Config(str(REPO / "alembic.ini"))
        cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
        cfg.attributes["configure_logger"] = False
        command.upgrade(cfg, "head")
        engine = make_engine(url)
        try:
            template: int | None = None
            for size in (s for s in SIZES if s <= max_rows):
                have = _rows(engine)
                if size > have and template is not None:
                    _fill(engine, template, per, size - have)
                table_rows = _rows(engine)
                best: dict[str, Any] | None = None
                for _ in range(repeats):
                    r = _sustained(engine, pool, SESSIONS, server)
                    if best is None or r["rate"] > best["rate"]:
                        best = r
                assert best is not None
                if template is None:
                    with engine.connect() as conn:
                        template = conn.execute(
                            text("SELECT min(session_id) FROM samples")
                        ).scalar()
                step = {
                    "table_rows": table_rows,
                    "samples_per_s": round(best["rate"]),
                    "client_cpu_us_per_row": round(best["client_cpu_us"], 2),
                    "server_cpu_us_per_row": None
                    if best["server_cpu_us"] is None
                    else round(best["server_cpu_us"], 2),
                    "table_mb": _table_mb(engine),
                    "client_rss_mb": round(_rss_mb(), 1),
                    "load_1min": round(os.getloadavg()[0], 2),
                }
                steps.append(step)
                print(
                    f"  {step['table_rows']:>11,} rows ({step['table_mb']:8.1f} MB): "
                    f"{step['samples_per_s']:>7} samples/s, CPU {step['client_cpu_us_per_row']}"
                    f" us/row here, {step['server_cpu_us_per_row']} us/row in the server, "
                    f"RSS {step['client_rss_mb']} MB, load {step['load_1min']}",
                    flush=True,
                )
        finally:
            engine.dispose()
    first, last = steps[0], steps[-1]
    cpu_ratio = (
        last["server_cpu_us_per_row"] / first["server_cpu_us_per_row"]
        if first["server_cpu_us_per_row"] and last["server_cpu_us_per_row"]
        else None
    )
    return {
        "max_rows": last["table_rows"],
        "window_rows": per * SESSIONS,
        "steps": steps,
        "rate_last_vs_first": round(last["samples_per_s"] / first["samples_per_s"], 2),
        "server_cpu_last_vs_first": None if cpu_ratio is None else round(cpu_ratio, 2),
        "flat": cpu_ratio is not None and abs(cpu_ratio - 1) <= FLAT_WITHIN,
    }


def plot(result: dict[str, Any], path: Path) -> None:
    """Throughput and the server's CPU per row against the table's rows (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = result["steps"]
    # The table's size in the middle of each measured window (the empty table's too).
    x = [s["table_rows"] + result["window_rows"] / 2 for s in steps]
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(x, [s["samples_per_s"] for s in steps], "o-", color="#1f77b4", label="samples/s")
    ax.set_xscale("log")
    ax.set_xlabel("rows in samples (mid-window; PostgreSQL, partitioned by month)")
    ax.set_ylabel("samples/s (wall clock)", color="#1f77b4")
    ax.set_ylim(bottom=0)
    ax2 = ax.twinx()
    ax2.plot(x, [s["server_cpu_us_per_row"] for s in steps], "s--", color="#d62728", label="server")
    ax2.plot(x, [s["client_cpu_us_per_row"] for s in steps], "^--", color="#2ca02c", label="client")
    ax2.set_ylabel("CPU µs per row")
    ax2.set_ylim(bottom=0)
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, ["samples/s", "server CPU µs/row", "client CPU µs/row"], loc="lower left")
    ax.set_title("Logging throughput against table size (sustained writer, durable PostgreSQL)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.log_growth", description=__doc__)
    ap.add_argument("--max-rows", type=int, default=10_000_000)
    ap.add_argument("--window", type=int, default=60_000, help="rows per measured window")
    ap.add_argument("--repeats", type=int, default=2, help="windows per size (best kept)")
    ap.add_argument("--plot", type=Path, help="write the plot (PNG) there")
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
    if args.max_rows < 0 or args.window < SESSIONS or args.repeats < 1:
        ap.error(f"--max-rows >= 0, --window >= {SESSIONS} and --repeats >= 1")
    t0 = time.monotonic()
    result = run(args.max_rows, args.window, args.repeats)
    result["seconds"] = round(time.monotonic() - t0, 1)
    print(
        f"rate at {result['max_rows']:,} rows vs empty: {result['rate_last_vs_first']}x; "
        f"server CPU per row: {result['server_cpu_last_vs_first']}x "
        f"({'flat' if result['flat'] else 'NOT flat'}); {result['seconds']} s"
    )
    if args.plot:
        plot(result, args.plot)
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
