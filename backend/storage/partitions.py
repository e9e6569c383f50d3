"""Monthly partitions of the PostgreSQL ``samples`` table (SQLite: one plain table).

Migration ``7b1f0c2d9e3a`` makes ``samples`` a table range-partitioned by ``wall_time``
(Unix seconds, the server's clock when the tick was logged) with one partition per UTC
month, named ``samples_yYYYYmMM``, plus ``samples_default`` for rows outside every monthly
partition, so an insert never fails for want of a partition. It installs two SQL
functions:

``rgame_create_sample_partition(month timestamp)``
    Create the partition of the UTC month containing ``month`` unless it exists; rows of
    that month already in the default partition are moved into it. Returns its name,
    or NULL when it existed.
``rgame_ensure_sample_partitions(months_ahead integer, around timestamptz)``
    The partitions of ``around``'s month and the ``months_ahead`` months after it; returns
    the names created.

Run ``python -m backend.storage.partitions [--months-ahead N]`` at deployment and then
monthly (cron, a Kubernetes CronJob; docker-compose runs it at every app start): the
months ahead exist before their first tick, so the default partition stays empty.
Creating a partition briefly locks ``samples`` (ACCESS EXCLUSIVE: writers wait, nothing
fails). Old months are detached and archived as whole partitions (``docs/scaling.md``).
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from datetime import datetime

from sqlalchemy import Connection, Engine, text

PARENT = "samples"
DEFAULT_PARTITION = "samples_default"
_PARTITION_NAME = re.compile(r"^samples_(y\d{4}m\d{2}|default)$")


def is_partition(name: str) -> bool:
    """Whether ``name`` is one of the partitions of ``samples`` (the models know the
    parent only; the migrations' model comparison skips these)."""
    return bool(_PARTITION_NAME.match(name))


def partition_name(month: datetime) -> str:
    """``samples_yYYYYmMM`` of the month containing ``month`` (UTC)."""
    return f"samples_y{month.year:04d}m{month.month:02d}"


def is_partitioned(conn: Connection) -> bool:
    """Whether this database's ``samples`` is partitioned (PostgreSQL at head)."""
    if conn.dialect.name != "postgresql":
        return False
    kind = conn.execute(
        text("SELECT c.relkind FROM pg_class c WHERE c.oid = to_regclass(:t)"), {"t": PARENT}
    ).scalar()
    return kind == "p"


def ensure_partitions(
    engine: Engine, months_ahead: int = 3, around: datetime | None = None
) -> list[str]:
    """Create the partitions of ``around``'s month (default: now) and ``months_ahead``
    after it; returns the names created (none on SQLite or when all exist).

    Raises
    ------
    ValueError
        If ``months_ahead`` is negative.
    """
    if months_ahead < 0:
        raise ValueError("months_ahead must be >= 0")
    with engine.begin() as conn:
        if not is_partitioned(conn):
            return []
        rows = conn.execute(
            text(
                "SELECT name FROM rgame_ensure_sample_partitions(:n, "
                "COALESCE(CAST(:around AS timestamptz), now())) AS name"
            ),
            {"n": months_ahead, "around": around},
        )
        return [r for (r,) in rows]


def partitions(engine: Engine) -> list[tuple[str, int]]:
    """``(partition, rows)`` of every partition of ``samples``, oldest first, the default
    last (empty on SQLite)."""
    with engine.connect() as conn:
        if not is_partitioned(conn):
            return []
        names = conn.execute(
            text(
                "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid "
                "WHERE i.inhparent = to_regclass(:t) ORDER BY c.relname"
            ),
            {"t": PARENT},
        ).scalars()
        out = []
        for name in names:
            if not is_partition(name):
                continue
            n = conn.execute(text(f'SELECT count(*) FROM "{name}"')).scalar_one()
            out.append((name, int(n)))
    out.sort(key=lambda p: (p[0] == DEFAULT_PARTITION, p[0]))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    from backend.core.config import get_settings
    from backend.core.db import make_engine

    ap = argparse.ArgumentParser(
        prog="python -m backend.storage.partitions",
        description="Create the coming months' partitions of the samples table (PostgreSQL).",
    )
    ap.add_argument("--months-ahead", type=int, default=3, help="after this month (default 3)")
    ap.add_argument("--list", action="store_true", help="then print every partition and rows")
    args = ap.parse_args(argv)
    if args.months_ahead < 0:
        ap.error("--months-ahead must be >= 0")
    engine = make_engine(get_settings().database_url)
    try:
        created = ensure_partitions(engine, args.months_ahead)
        for name in created:
            print(f"created {name}")
        if args.list:
            for name, n in partitions(engine):
                print(f"{name}\t{n}")
    finally:
        engine.dispose()
    return 0


if __name__ == "__main__":
    sys.exit(main())
