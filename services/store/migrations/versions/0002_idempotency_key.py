"""idempotency keys of uploads (unique per manifold) and the request's checksum

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("manifold_versions") as batch:
        batch.add_column(sa.Column("idempotency_key", sa.String(length=128), nullable=True))
        batch.add_column(sa.Column("request_sha256", sa.String(length=64), nullable=True))
    op.create_index(
        "uq_manifold_versions_idempotency",
        "manifold_versions",
        ["manifold_id", "idempotency_key"],
        unique=True,
    )


def downgrade() -> None:
    op.drop_index("uq_manifold_versions_idempotency", table_name="manifold_versions")
    with op.batch_alter_table("manifold_versions") as batch:
        batch.drop_column("request_sha256")
        batch.drop_column("idempotency_key")
