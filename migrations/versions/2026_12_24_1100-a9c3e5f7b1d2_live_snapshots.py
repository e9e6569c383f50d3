"""Live snapshots: a live session's latest figures and its learner history, published by
the process that ticks it, so the dashboard's process answers from the database. Two new
tables only.

Revision ID: a9c3e5f7b1d2
Revises: e2b7c9d41a6f
Create Date: 2026-12-24 11:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "a9c3e5f7b1d2"
down_revision: str | Sequence[str] | None = "e2b7c9d41a6f"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON_DOC = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "live_snapshots",
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("replica", sa.String(length=8), nullable=False),
        sa.Column("published_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("status", JSON_DOC, nullable=False),
        sa.Column("lag", JSON_DOC, nullable=False),
        sa.Column("learner", JSON_DOC, nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name=op.f("fk_live_snapshots_session_id_sessions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("session_id", name=op.f("pk_live_snapshots")),
    )
    op.create_table(
        "learner_history",
        sa.Column("session_id", sa.Integer(), nullable=False),
        sa.Column("tick", sa.BigInteger(), nullable=False),
        sa.Column("entry", JSON_DOC, nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name=op.f("fk_learner_history_session_id_sessions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("session_id", "tick", name=op.f("pk_learner_history")),
    )


def downgrade() -> None:
    op.drop_table("learner_history")
    op.drop_table("live_snapshots")
