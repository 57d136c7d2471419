"""manifolds, immutable numbered versions and their checksummed arrays

Revision ID: 0001
Revises:
Create Date: 2025-01-01
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "manifolds",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("last_version", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_manifolds")),
        sa.UniqueConstraint("name", name=op.f("uq_manifolds_name")),
    )
    op.create_table(
        "manifold_versions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("manifold_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("task", sa.String(length=64), nullable=False),
        sa.Column("method", sa.String(length=64), nullable=False),
        sa.Column("hyperparams", sa.JSON(), nullable=False),
        sa.Column("model_meta", sa.JSON(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("sequence_ids", sa.JSON(), nullable=False),
        sa.Column("n_samples", sa.Integer(), nullable=False),
        sa.Column("latent_dim", sa.Integer(), nullable=False),
        sa.Column("posture_dim", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["manifold_id"],
            ["manifolds.id"],
            name=op.f("fk_manifold_versions_manifold_id_manifolds"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_manifold_versions")),
        sa.UniqueConstraint("manifold_id", "version", name="uq_manifold_version"),
    )
    op.create_index(
        op.f("ix_manifold_versions_manifold_id"), "manifold_versions", ["manifold_id"]
    )
    op.create_index(op.f("ix_manifold_versions_task"), "manifold_versions", ["task"])
    op.create_table(
        "version_arrays",
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("dtype", sa.String(length=8), nullable=False),
        sa.Column("shape", sa.JSON(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["manifold_versions.id"],
            name=op.f("fk_version_arrays_version_id_manifold_versions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("version_id", "role", name=op.f("pk_version_arrays")),
    )


def downgrade() -> None:
    op.drop_table("version_arrays")
    op.drop_index(op.f("ix_manifold_versions_task"), table_name="manifold_versions")
    op.drop_index(op.f("ix_manifold_versions_manifold_id"), table_name="manifold_versions")
    op.drop_table("manifold_versions")
    op.drop_table("manifolds")
