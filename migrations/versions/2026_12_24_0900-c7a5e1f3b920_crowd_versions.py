"""The crowd trainer: crowd_versions (each rebuild of a scope's crowd policy, its lineage,
data window, participants and weights, field test and gate decision), crowd_leases (one
trainer at a time), and sessions.start_policy_id (the saved policy a session's learner
started from, e.g. a crowd version). New tables and a nullable column only.

Revision ID: c7a5e1f3b920
Revises: c4d8a1f3b2e6
Create Date: 2026-12-24 09:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "c7a5e1f3b920"
down_revision: str | Sequence[str] | None = "c4d8a1f3b2e6"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON_DOC = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "crowd_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("scope", sa.String(length=64), nullable=False),
        sa.Column("number", sa.Integer(), nullable=False),
        sa.Column("policy_id", sa.Integer(), nullable=False),
        sa.Column("parent_id", sa.Integer(), nullable=True),
        sa.Column(
            "status",
            sa.Enum(
                "trained",
                "evaluating",
                "promoted",
                "rejected",
                "failed",
                name="crowdversionstatus",
                native_enum=False,
                length=14,
            ),
            nullable=False,
        ),
        sa.Column("mode", sa.String(length=16), nullable=False),
        sa.Column("threshold", sa.Float(), nullable=False),
        sa.Column("applied_mode", sa.String(length=16), nullable=False),
        sa.Column("learner_kind", sa.String(length=32), nullable=False),
        sa.Column("after_sample_id", sa.BigInteger(), nullable=False),
        sa.Column("through_sample_id", sa.BigInteger(), nullable=False),
        sa.Column("first_wall_time", sa.Float(precision=53), nullable=True),
        sa.Column("last_wall_time", sa.Float(precision=53), nullable=True),
        sa.Column("pairs_total", sa.BigInteger(), nullable=False),
        sa.Column("pairs_new", sa.BigInteger(), nullable=False),
        sa.Column("pairs_held", sa.BigInteger(), nullable=False),
        sa.Column("training_points", sa.Integer(), nullable=False),
        sa.Column("participants", sa.Integer(), nullable=False),
        sa.Column("demonstrators", JSON_DOC, nullable=False),
        sa.Column("evaluation_id", sa.Integer(), nullable=True),
        sa.Column("successes", sa.Integer(), nullable=True),
        sa.Column("trials", sa.Integer(), nullable=True),
        sa.Column("success_rate", sa.Float(), nullable=True),
        sa.Column("hcc_rate", sa.Float(), nullable=True),
        sa.Column("decision", JSON_DOC, nullable=True),
        sa.Column("train_seconds", sa.Float(), nullable=True),
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("decided_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["evaluation_id"],
            ["evaluations.id"],
            name=op.f("fk_crowd_versions_evaluation_id_evaluations"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["parent_id"],
            ["crowd_versions.id"],
            name=op.f("fk_crowd_versions_parent_id_crowd_versions"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["policy_id"],
            ["policies.id"],
            name=op.f("fk_crowd_versions_policy_id_policies"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_crowd_versions")),
        sa.UniqueConstraint("scope", "number", name=op.f("uq_crowd_versions_scope_number")),
    )
    op.create_index(
        "ix_crowd_versions_scope_status", "crowd_versions", ["scope", "status"], unique=False
    )
    op.create_table(
        "crowd_leases",
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("holder", sa.String(length=128), nullable=False),
        sa.Column("expires_at", sa.Float(precision=53), nullable=False),
        sa.PrimaryKeyConstraint("name", name=op.f("pk_crowd_leases")),
    )
    with op.batch_alter_table("sessions") as batch:
        batch.add_column(sa.Column("start_policy_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(
            op.f("fk_sessions_start_policy_id_policies"),
            "policies",
            ["start_policy_id"],
            ["id"],
            ondelete="SET NULL",
        )


def downgrade() -> None:
    with op.batch_alter_table("sessions") as batch:
        batch.drop_constraint(op.f("fk_sessions_start_policy_id_policies"), type_="foreignkey")
        batch.drop_column("start_policy_id")
    op.drop_table("crowd_leases")
    op.drop_index("ix_crowd_versions_scope_status", table_name="crowd_versions")
    op.drop_table("crowd_versions")
