"""A study's choice to keep its trials' learners: each real trial that learned something
saves its learner as a policy at its end (the default, as before), or, for a large study
whose learners would fill the disk, none. One column, true for the studies that exist.

Revision ID: d3f9a7c2e5b8
Revises: b4d8f2a6c1e3
Create Date: 2026-12-25 01:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "d3f9a7c2e5b8"
down_revision: str | Sequence[str] | None = "b4d8f2a6c1e3"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "studies",
        sa.Column("keep_trial_learners", sa.Boolean(), nullable=False, server_default=sa.true()),
    )


def downgrade() -> None:
    with op.batch_alter_table("studies") as batch:
        batch.drop_column("keep_trial_learners")
