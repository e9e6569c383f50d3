"""Crowd studies: studies, their conditions, participants, participants' trials and
questionnaire answers (backend/studies/, docs/studies.md). New tables only; ``users.role``
gains the value ``researcher``, a string like the others (no DDL).

Revision ID: d4a0365c5b0b
Revises: 7b1f0c2d9e3a
Create Date: 2026-12-23 22:30:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "d4a0365c5b0b"
down_revision: str | Sequence[str] | None = "7b1f0c2d9e3a"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

JSON_DOC = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")


def upgrade() -> None:
    op.create_table(
        "studies",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("slug", sa.String(length=64), nullable=False),
        sa.Column("title", sa.String(length=200), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("expected_minutes", sa.Integer(), nullable=False),
        sa.Column("platform", sa.String(length=32), nullable=False),
        sa.Column("task", sa.String(length=64), nullable=True),
        sa.Column("trials_per_participant", sa.Integer(), nullable=False),
        sa.Column("trial_seconds", sa.Float(), nullable=False),
        sa.Column("extra_trials", sa.Integer(), nullable=False),
        sa.Column("locations", JSON_DOC, nullable=False),
        sa.Column("practice", sa.Boolean(), nullable=False),
        sa.Column("practice_seconds", sa.Float(), nullable=False),
        sa.Column("consent_md", sa.Text(), nullable=False),
        sa.Column("instructions_md", sa.Text(), nullable=False),
        sa.Column("questionnaire", JSON_DOC, nullable=True),
        sa.Column("target_per_condition", sa.Integer(), nullable=False),
        sa.Column("opens_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("closes_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("completion_codes", JSON_DOC, nullable=False),
        sa.Column("completion_redirect", sa.String(length=500), nullable=True),
        sa.Column("entry_params", JSON_DOC, nullable=False),
        sa.Column("min_active_share", sa.Float(), nullable=False),
        sa.Column("abandon_after_seconds", sa.Float(), nullable=False),
        sa.Column(
            "state",
            sa.Enum(
                "draft", "open", "paused", "closed", name="studystate", native_enum=False, length=10
            ),
            nullable=False,
        ),
        sa.Column("owner_id", sa.Integer(), nullable=True),
        sa.Column(
            "created_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["users.id"], name=op.f("fk_studies_owner_id_users"), ondelete="SET NULL"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_studies")),
        sa.UniqueConstraint("slug", name=op.f("uq_studies_slug")),
    )
    op.create_table(
        "study_conditions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("learner_kind", sa.String(length=32), nullable=False),
        sa.Column("learner_params", JSON_DOC, nullable=False),
        sa.Column("tau", sa.Float(), nullable=False),
        sa.Column("hgc_offered", sa.Boolean(), nullable=False),
        sa.Column(
            "start_policy",
            sa.Enum("fresh", "policy", "crowd", name="startpolicy", native_enum=False, length=10),
            nullable=False,
        ),
        sa.Column("start_policy_id", sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(
            ["start_policy_id"],
            ["policies.id"],
            name=op.f("fk_study_conditions_start_policy_id_policies"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["study_id"],
            ["studies.id"],
            name=op.f("fk_study_conditions_study_id_studies"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_study_conditions")),
        sa.UniqueConstraint("study_id", "name", name=op.f("uq_study_conditions_study_id_name")),
    )
    op.create_table(
        "participants",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=False),
        sa.Column("condition_id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("platform", sa.String(length=16), nullable=False),
        sa.Column("platform_pid", sa.String(length=128), nullable=True),
        sa.Column("platform_study", sa.String(length=128), nullable=True),
        sa.Column("platform_session", sa.String(length=128), nullable=True),
        sa.Column("submit_to", sa.String(length=256), nullable=True),
        sa.Column("entry_params", JSON_DOC, nullable=False),
        sa.Column("device", sa.String(length=16), nullable=True),
        sa.Column(
            "status",
            sa.Enum(
                "arrived",
                "consented",
                "declined",
                "practising",
                "trial",
                "completed",
                "abandoned",
                "excluded",
                name="participantstatus",
                native_enum=False,
                length=14,
            ),
            nullable=False,
        ),
        sa.Column("current_trial", sa.Integer(), nullable=False),
        sa.Column("trials_counted", sa.Integer(), nullable=False),
        sa.Column(
            "arrived_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("consented_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("declined_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("completed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("abandoned_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("excluded_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("exclude_reason", sa.String(length=500), nullable=True),
        sa.Column(
            "last_seen_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("completion_code", sa.String(length=64), nullable=True),
        sa.ForeignKeyConstraint(
            ["condition_id"],
            ["study_conditions.id"],
            name=op.f("fk_participants_condition_id_study_conditions"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["study_id"],
            ["studies.id"],
            name=op.f("fk_participants_study_id_studies"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["user_id"],
            ["users.id"],
            name=op.f("fk_participants_user_id_users"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_participants")),
        sa.UniqueConstraint(
            "study_id",
            "platform",
            "platform_pid",
            name=op.f("uq_participants_study_id_platform_platform_pid"),
        ),
        sa.UniqueConstraint("user_id", name=op.f("uq_participants_user_id")),
    )
    with op.batch_alter_table("participants", schema=None) as batch_op:
        batch_op.create_index(
            "ix_participants_study_id_status", ["study_id", "status"], unique=False
        )

    op.create_table(
        "participant_trials",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("practice", sa.Boolean(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("start_location", sa.Integer(), nullable=True),
        sa.Column("seed", sa.BigInteger(), nullable=False),
        sa.Column("trial_ticks", sa.Integer(), nullable=False),
        sa.Column("ticks", sa.Integer(), nullable=True),
        sa.Column("active_ticks", sa.Integer(), nullable=True),
        sa.Column("active_share", sa.Float(), nullable=True),
        sa.Column("counted", sa.Boolean(), nullable=True),
        sa.Column("inactive", sa.Boolean(), nullable=False),
        sa.Column("score", sa.Integer(), nullable=True),
        sa.Column("success", sa.Boolean(), nullable=True),
        sa.Column(
            "started_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(
            ["participant_id"],
            ["participants.id"],
            name=op.f("fk_participant_trials_participant_id_participants"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name=op.f("fk_participant_trials_session_id_sessions"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_participant_trials")),
        sa.UniqueConstraint(
            "participant_id", "index", name=op.f("uq_participant_trials_participant_id_index")
        ),
    )
    op.create_table(
        "questionnaire_answers",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("participant_id", sa.Integer(), nullable=False),
        sa.Column("item", sa.String(length=32), nullable=False),
        sa.Column("value_int", sa.Integer(), nullable=True),
        sa.Column("value_text", sa.Text(), nullable=True),
        sa.Column(
            "answered_at", sa.DateTime(timezone=True), server_default=sa.func.now(), nullable=False
        ),
        sa.ForeignKeyConstraint(
            ["participant_id"],
            ["participants.id"],
            name=op.f("fk_questionnaire_answers_participant_id_participants"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_questionnaire_answers")),
        sa.UniqueConstraint(
            "participant_id", "item", name=op.f("uq_questionnaire_answers_participant_id_item")
        ),
    )


def downgrade() -> None:
    op.drop_table("questionnaire_answers")
    op.drop_table("participant_trials")
    with op.batch_alter_table("participants", schema=None) as batch_op:
        batch_op.drop_index("ix_participants_study_id_status")

    op.drop_table("participants")
    op.drop_table("study_conditions")
    op.drop_table("studies")
