"""PostgreSQL: samples range-partitioned by wall_time, one partition per UTC month.

Declarative partitioning (``PARTITION BY RANGE (wall_time)``): monthly partitions
``samples_yYYYYmMM`` for every month that has rows and this month plus the next 3, and a
``samples_default`` partition so that no insert ever fails; SQL functions create the coming
months (``backend/storage/partitions.py``, ``python -m backend.storage.partitions``).

A unique constraint of a partitioned table must contain the partition key: the primary key
becomes ``(id, wall_time)`` and the per-tick key ``(session_id, tick, wall_time)``. The
writer fixes ``wall_time`` when it buffers a tick, so a retried row carries the same value
and ``ON CONFLICT (session_id, tick, wall_time) DO NOTHING`` keeps storing each tick once.
Rows are copied into the new table in one transaction (a large table wants a maintenance
window). SQLite: nothing changes.

Downgrade: back to one plain table (rows copied; should two rows share a
``(session_id, tick)`` with different ``wall_time``, the first is kept).

Revision ID: 7b1f0c2d9e3a
Revises: 5ec0a7c1d2b4
Create Date: 2026-12-14 00:30:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "7b1f0c2d9e3a"
down_revision: str | Sequence[str] | None = "5ec0a7c1d2b4"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

MONTHS_AHEAD = 3

# The partition of one UTC month; rows of that month found in the default partition move
# into it (ATTACH checks the default holds none of them). samples is locked first, then
# the default partition: the order writers take them in.
CREATE_PARTITION = r"""
CREATE OR REPLACE FUNCTION rgame_create_sample_partition(month timestamp)
RETURNS text LANGUAGE plpgsql AS $$
DECLARE
    lo timestamp := date_trunc('month', month);
    hi timestamp := date_trunc('month', month) + interval '1 month';
    lo_s double precision := extract(epoch FROM lo);
    hi_s double precision := extract(epoch FROM hi);
    name text := format('samples_y%sm%s', to_char(lo, 'YYYY'), to_char(lo, 'MM'));
BEGIN
    IF to_regclass(name) IS NOT NULL THEN
        RETURN NULL;
    END IF;
    LOCK TABLE samples IN ACCESS EXCLUSIVE MODE;
    LOCK TABLE samples_default IN ACCESS EXCLUSIVE MODE;
    IF EXISTS (SELECT 1 FROM samples_default WHERE wall_time >= lo_s AND wall_time < hi_s)
    THEN
        EXECUTE format('CREATE TABLE %I (LIKE samples INCLUDING DEFAULTS)', name);
        EXECUTE format(
            'WITH moved AS (DELETE FROM samples_default WHERE wall_time >= %s '
            'AND wall_time < %s RETURNING *) INSERT INTO %I SELECT * FROM moved',
            lo_s, hi_s, name);
        EXECUTE format(
            'ALTER TABLE samples ATTACH PARTITION %I FOR VALUES FROM (%s) TO (%s)',
            name, lo_s, hi_s);
    ELSE
        EXECUTE format(
            'CREATE TABLE %I PARTITION OF samples FOR VALUES FROM (%s) TO (%s)',
            name, lo_s, hi_s);
    END IF;
    RETURN name;
END $$;
"""

ENSURE_PARTITIONS = r"""
CREATE OR REPLACE FUNCTION rgame_ensure_sample_partitions(
    months_ahead integer, around timestamptz DEFAULT now())
RETURNS SETOF text LANGUAGE plpgsql AS $$
DECLARE
    m integer;
    made text;
BEGIN
    FOR m IN 0..months_ahead LOOP
        made := rgame_create_sample_partition(
            (date_trunc('month', around AT TIME ZONE 'UTC') + make_interval(months => m)));
        IF made IS NOT NULL THEN
            RETURN NEXT made;
        END IF;
    END LOOP;
END $$;
"""

CONSTRAINTS_UPGRADE = """
ALTER TABLE samples ADD CONSTRAINT pk_samples PRIMARY KEY (id, wall_time);
ALTER TABLE samples ADD CONSTRAINT uq_samples_session_id_tick_wall_time
    UNIQUE (session_id, tick, wall_time);
ALTER TABLE samples ADD CONSTRAINT fk_samples_session_id_sessions
    FOREIGN KEY (session_id) REFERENCES sessions (id) ON DELETE CASCADE;
ALTER TABLE samples ADD CONSTRAINT fk_samples_episode_id_episodes
    FOREIGN KEY (episode_id) REFERENCES episodes (id) ON DELETE SET NULL;
CREATE INDEX ix_samples_episode_id ON samples (episode_id);
"""

CONSTRAINTS_DOWNGRADE = """
ALTER TABLE samples ADD CONSTRAINT pk_samples PRIMARY KEY (id);
ALTER TABLE samples ADD CONSTRAINT uq_samples_session_id_tick UNIQUE (session_id, tick);
ALTER TABLE samples ADD CONSTRAINT fk_samples_session_id_sessions
    FOREIGN KEY (session_id) REFERENCES sessions (id) ON DELETE CASCADE;
ALTER TABLE samples ADD CONSTRAINT fk_samples_episode_id_episodes
    FOREIGN KEY (episode_id) REFERENCES episodes (id) ON DELETE SET NULL;
CREATE INDEX ix_samples_episode_id ON samples (episode_id);
"""


def _sql(block: str) -> None:
    for stmt in block.split(";"):
        if stmt.strip():
            op.execute(stmt)


def _swap_out_old() -> None:
    # The old table keeps its data until it is copied; its index-backed names must go.
    op.execute("ALTER TABLE samples RENAME TO samples_old")
    op.execute("ALTER TABLE samples_old DROP CONSTRAINT pk_samples")
    for name in ("uq_samples_session_id_tick", "uq_samples_session_id_tick_wall_time"):
        op.execute(f"ALTER TABLE samples_old DROP CONSTRAINT IF EXISTS {name}")
    op.execute("DROP INDEX IF EXISTS ix_samples_episode_id")


def _finish() -> None:
    # The id sequence (from BIGSERIAL) moves to the new table before the old one is dropped.
    op.execute("ALTER SEQUENCE samples_id_seq OWNED BY samples.id")
    op.execute("DROP TABLE samples_old")


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    _swap_out_old()
    op.execute(
        "CREATE TABLE samples (LIKE samples_old INCLUDING DEFAULTS) PARTITION BY RANGE (wall_time)"
    )
    _sql(CONSTRAINTS_UPGRADE)
    op.execute("CREATE TABLE samples_default PARTITION OF samples DEFAULT")
    op.execute(CREATE_PARTITION)
    op.execute(ENSURE_PARTITIONS)
    # Every month that has rows, then this month and the coming ones.
    op.execute(
        "SELECT rgame_create_sample_partition(m) FROM (SELECT DISTINCT "
        "date_trunc('month', to_timestamp(wall_time) AT TIME ZONE 'UTC') AS m "
        "FROM samples_old) AS months ORDER BY m"
    )
    op.execute(f"SELECT rgame_ensure_sample_partitions({MONTHS_AHEAD})")
    op.execute("INSERT INTO samples SELECT * FROM samples_old")
    _finish()


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute("ALTER TABLE samples RENAME TO samples_old")
    op.execute("ALTER TABLE samples_old DROP CONSTRAINT pk_samples")
    op.execute("ALTER TABLE samples_old DROP CONSTRAINT uq_samples_session_id_tick_wall_time")
    op.execute("DROP INDEX IF EXISTS ix_samples_episode_id")
    op.execute("CREATE TABLE samples (LIKE samples_old INCLUDING DEFAULTS)")
    _sql(CONSTRAINTS_DOWNGRADE)
    op.execute(
        "INSERT INTO samples SELECT * FROM samples_old ORDER BY session_id, tick, id "
        "ON CONFLICT (session_id, tick) DO NOTHING"
    )
    _finish()
    op.execute("DROP FUNCTION IF EXISTS rgame_ensure_sample_partitions(integer, timestamptz)")
    op.execute("DROP FUNCTION IF EXISTS rgame_create_sample_partition(timestamp)")
