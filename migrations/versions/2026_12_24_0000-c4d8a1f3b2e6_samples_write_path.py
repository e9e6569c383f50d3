"""PostgreSQL: the per-tick log's write path — samples' references checked once per
statement instead of once per row, and its JSON fields stored as ``json``, not ``jsonb``.

A foreign key checks every inserted row on its own (a trigger per row running
``SELECT … FOR KEY SHARE`` on the referenced row): for the per-tick log, written in
batches of thousands by ``COPY``, that was half the server's work (≈ 4.5 µs of ≈ 9 µs a
row). Its two foreign keys (``session_id`` → ``sessions``, ``episode_id`` → ``episodes``)
are replaced by triggers that keep the same guarantees:

* ``rgame_samples_references`` (after INSERT or UPDATE on ``samples``, once per statement,
  with the statement's rows as a transition table) locks the distinct sessions and episodes
  the rows name ``FOR KEY SHARE`` — as the foreign key does, so a concurrent delete of one
  waits for the writer's commit — and raises ``foreign_key_violation`` (SQLSTATE 23503, an
  ``IntegrityError``, as before) if one does not exist;
* ``rgame_sessions_delete_samples`` (before DELETE on ``sessions``, per row) deletes the
  session's samples (was ``ON DELETE CASCADE``); before, so the episodes' cascade finds no
  samples left to update;
* ``rgame_episodes_unlink_samples`` (after DELETE on ``episodes``, per row) sets their
  samples' ``episode_id`` to NULL (was ``ON DELETE SET NULL``).

``samples.sim_state`` and ``samples.info`` become ``json`` (the text as written, checked
for syntax) instead of ``jsonb`` (parsed into a binary tree at insert): nothing queries them
in the database — exports and replays read them whole — and parsing was a third of the
server's work per row (≈ 3 µs). The other tables keep ``jsonb``. Changing the type rewrites
the table: a large one wants a maintenance window.

Like the foreign key's, the checks assume READ COMMITTED (the default) for a transaction
that deletes sessions: each statement of a trigger sees what was committed before it.
Rows written straight into a partition skip the check (the writer and the partition
functions write through ``samples``). SQLite keeps its foreign keys (the models create them
there only).

Revision ID: c4d8a1f3b2e6
Revises: d4a0365c5b0b
Create Date: 2026-12-24 00:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "c4d8a1f3b2e6"
down_revision: str | Sequence[str] | None = "d4a0365c5b0b"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# One check per referenced table: lock what the rows refer to, then find one that is missing.
_CHECK = """
    PERFORM 1 FROM {table} WHERE id IN (SELECT {column} FROM new_samples) ORDER BY id
        FOR KEY SHARE;
    SELECT n.{column} INTO missing FROM new_samples n
        WHERE n.{column} IS NOT NULL
          AND NOT EXISTS (SELECT 1 FROM {table} t WHERE t.id = n.{column})
        LIMIT 1;
    IF FOUND THEN
        RAISE EXCEPTION USING
            ERRCODE = 'foreign_key_violation',
            CONSTRAINT = '{constraint}',
            TABLE = 'samples',
            MESSAGE = 'insert or update on table "samples" violates foreign key '
                'constraint "{constraint}"',
            DETAIL = format('Key ({column})=(%s) is not present in table "{table}".', missing);
    END IF;
"""

REFERENCES = (
    """
CREATE OR REPLACE FUNCTION rgame_samples_check_references()
RETURNS trigger LANGUAGE plpgsql AS $$
DECLARE
    missing bigint;
BEGIN"""
    + _CHECK.format(
        table="sessions", column="session_id", constraint="fk_samples_session_id_sessions"
    )
    + _CHECK.format(
        table="episodes", column="episode_id", constraint="fk_samples_episode_id_episodes"
    )
    + """
    RETURN NULL;
END $$;
"""
)

SESSION_DELETE = """
CREATE OR REPLACE FUNCTION rgame_session_delete_samples()
RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    DELETE FROM samples WHERE session_id = OLD.id;
    RETURN OLD;
END $$;
"""

EPISODE_DELETE = """
CREATE OR REPLACE FUNCTION rgame_episode_unlink_samples()
RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    UPDATE samples SET episode_id = NULL WHERE episode_id = OLD.id;
    RETURN NULL;
END $$;
"""

TRIGGERS = """
CREATE TRIGGER rgame_samples_references_insert AFTER INSERT ON samples
    REFERENCING NEW TABLE AS new_samples
    FOR EACH STATEMENT EXECUTE FUNCTION rgame_samples_check_references();
CREATE TRIGGER rgame_samples_references_update AFTER UPDATE ON samples
    REFERENCING NEW TABLE AS new_samples
    FOR EACH STATEMENT EXECUTE FUNCTION rgame_samples_check_references();
CREATE TRIGGER rgame_sessions_delete_samples BEFORE DELETE ON sessions
    FOR EACH ROW EXECUTE FUNCTION rgame_session_delete_samples();
CREATE TRIGGER rgame_episodes_unlink_samples AFTER DELETE ON episodes
    FOR EACH ROW EXECUTE FUNCTION rgame_episode_unlink_samples();
"""

DROP = """
DROP TRIGGER IF EXISTS rgame_samples_references_insert ON samples;
DROP TRIGGER IF EXISTS rgame_samples_references_update ON samples;
DROP TRIGGER IF EXISTS rgame_sessions_delete_samples ON sessions;
DROP TRIGGER IF EXISTS rgame_episodes_unlink_samples ON episodes;
DROP FUNCTION IF EXISTS rgame_samples_check_references();
DROP FUNCTION IF EXISTS rgame_session_delete_samples();
DROP FUNCTION IF EXISTS rgame_episode_unlink_samples();
"""

FOREIGN_KEYS = """
ALTER TABLE samples ADD CONSTRAINT fk_samples_session_id_sessions
    FOREIGN KEY (session_id) REFERENCES sessions (id) ON DELETE CASCADE;
ALTER TABLE samples ADD CONSTRAINT fk_samples_episode_id_episodes
    FOREIGN KEY (episode_id) REFERENCES episodes (id) ON DELETE SET NULL;
"""


def _sql(block: str) -> None:
    for stmt in block.split(";\n"):
        if stmt.strip():
            op.execute(stmt)


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute("ALTER TABLE samples DROP CONSTRAINT fk_samples_session_id_sessions")
    op.execute("ALTER TABLE samples DROP CONSTRAINT fk_samples_episode_id_episodes")
    for fn in (REFERENCES, SESSION_DELETE, EPISODE_DELETE):
        op.execute(fn)
    _sql(TRIGGERS)
    op.execute(
        "ALTER TABLE samples ALTER COLUMN sim_state TYPE json USING sim_state::json, "
        "ALTER COLUMN info TYPE json USING info::json"
    )


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute(
        "ALTER TABLE samples ALTER COLUMN sim_state TYPE jsonb USING sim_state::jsonb, "
        "ALTER COLUMN info TYPE jsonb USING info::jsonb"
    )
    _sql(DROP)
    _sql(FOREIGN_KEYS)
