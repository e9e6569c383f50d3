"""The shootout challenge: shootouts (a person against a scope's current crowd policy,
shot by shot, its live session and its result). A new table only.

Revision ID: e2b7c9d41a6f
Revises: c7a5e1f3b920
Create Date: 2026-12-24 10:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "e2b7c9d41a6f"
down_revision: str | Sequence[str] | None = "c7a5e1f3b920"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON_DOC = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "shootouts",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("scope", sa.String(length=64), nullable=False),
        sa.Column("version_number", sa.Integer(), nullable=False),
        sa.Column("policy_id", sa.Integer(), nullable=True),
        sa.Column("human_role", sa.String(length=16), nullable=False),
        sa.Column("locations", JSON_DOC, nullable=False),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("shot_seconds", sa.Float(), nullable=False),
        sa.Column(
            "state",
            sa.Enum(
                "playing",
                "finished",
                "abandoned",
                name="shootoutstate",
                native_enum=False,
                length=13,
            ),
            nullable=False,
        ),
        sa.Column("shots", JSON_DOC, nullable=False),
        sa.Column("human_points", sa.Integer(), nullable=False),
        sa.Column("robot_points", sa.Integer(), nullable=False),
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["policy_id"],
            ["policies.id"],
            name=op.f("fk_shootouts_policy_id_policies"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name=op.f("fk_shootouts_session_id_sessions"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["user_id"], ["users.id"], name=op.f("fk_shootouts_user_id_users"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_shootouts")),
        sa.UniqueConstraint("session_id", name=op.f("uq_shootouts_session_id")),
    )
    op.create_index(
        "ix_shootouts_state_finished_at", "shootouts", ["state", "finished_at"], unique=False
    )
    op.create_index(op.f("ix_shootouts_user_id"), "shootouts", ["user_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_shootouts_user_id"), table_name="shootouts")
    op.drop_index("ix_shootouts_state_finished_at", table_name="shootouts")
    op.drop_table("shootouts")
