"""users.token_version: a per-user counter carried in every token as ``ver``.

Logout and password change bump it, so every token issued before is refused (revocation
without a denylist). Existing rows start at 0, which is what tokens issued before this
revision (no ``ver`` claim) are read as, so they stay valid until their user's next bump.

Revision ID: 5ec0a7c1d2b4
Revises: e52f7f828de7
Create Date: 2026-12-13 23:55:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "5ec0a7c1d2b4"
down_revision: str | Sequence[str] | None = "e52f7f828de7"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("users") as batch:
        batch.add_column(
            sa.Column("token_version", sa.Integer(), server_default="0", nullable=False)
        )


def downgrade() -> None:
    with op.batch_alter_table("users") as batch:
        batch.drop_column("token_version")
