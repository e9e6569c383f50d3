"""Remote session control for multi-process layouts: a live session's newest frame in its
snapshot (a researcher watches a participant's trial from another process), and an end
request on the session row (that process asks the session's own process to end it). Two
nullable columns.

Revision ID: b4d8f2a6c1e3
Revises: a9c3e5f7b1d2
Create Date: 2026-12-24 12:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "b4d8f2a6c1e3"
down_revision: str | Sequence[str] | None = "a9c3e5f7b1d2"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("live_snapshots", sa.Column("frame", sa.Text(), nullable=True))
    op.add_column("sessions", sa.Column("end_request", sa.String(length=200), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("sessions") as batch:
        batch.drop_column("end_request")
    with op.batch_alter_table("live_snapshots") as batch:
        batch.drop_column("frame")
