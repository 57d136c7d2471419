"""Database tables (SQLAlchemy 2, ``Mapped``); the API shapes are in ``schemas.py``.

A *manifold* is a name; its *versions* are immutable and numbered 1, 2, ...
(``Manifold.last_version`` counts every version ever created, so a deleted
number is never reused). Each version's latent and posture arrays are stored
as raw little-endian float64 blobs with a SHA-256 checksum (``VersionArray``).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

NAME_LENGTH = 64


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class Manifold(Base):
    __tablename__ = "manifolds"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    last_version: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    versions: Mapped[list[ManifoldVersion]] = relationship(
        back_populates="manifold",
        order_by="ManifoldVersion.version",
        cascade="all, delete-orphan",
        passive_deletes=True,
    )


class ManifoldVersion(Base):
    __tablename__ = "manifold_versions"
    __table_args__ = (
        UniqueConstraint("manifold_id", "version", name="uq_manifold_version"),
        # NULLs are distinct: uploads without a key never collide.
        Index("uq_manifold_versions_idempotency", "manifold_id", "idempotency_key", unique=True),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    manifold_id: Mapped[int] = mapped_column(
        ForeignKey("manifolds.id", ondelete="CASCADE"), index=True
    )
    version: Mapped[int] = mapped_column(Integer)
    task: Mapped[str] = mapped_column(String(NAME_LENGTH), index=True)
    method: Mapped[str] = mapped_column(String(NAME_LENGTH))
    # The model's hyper-parameters (UKR ``params``).
    hyperparams: Mapped[dict[str, Any]] = mapped_column(default=dict)
    # Everything else of the model document except the big arrays (scalars,
    # small vectors such as the latent extent), to rebuild the model exactly.
    model_meta: Mapped[dict[str, Any]] = mapped_column(default=dict)
    metrics: Mapped[dict[str, Any]] = mapped_column(default=dict)
    sequence_ids: Mapped[list[Any]] = mapped_column(default=list)
    n_samples: Mapped[int] = mapped_column(Integer)
    latent_dim: Mapped[int] = mapped_column(Integer)
    posture_dim: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    # The upload's Idempotency-Key (unique per manifold) and the SHA-256 of its body, so a
    # retried upload gets this version back and a different body under the same key a 409.
    idempotency_key: Mapped[str | None] = mapped_column(String(128), default=None)
    request_sha256: Mapped[str | None] = mapped_column(String(64), default=None)

    manifold: Mapped[Manifold] = relationship(back_populates="versions")
    arrays: Mapped[list[VersionArray]] = relationship(
        back_populates="owner",
        cascade="all, delete-orphan",
        passive_deletes=True,
        lazy="raise",
    )


class VersionArray(Base):
    """One array of a version: ``latent`` (n, q) or ``postures`` (n, D), float64 LE."""

    __tablename__ = "version_arrays"

    version_id: Mapped[int] = mapped_column(
        ForeignKey("manifold_versions.id", ondelete="CASCADE"), primary_key=True
    )
    role: Mapped[str] = mapped_column(String(16), primary_key=True)
    dtype: Mapped[str] = mapped_column(String(8), default="<f8")
    shape: Mapped[list[Any]] = mapped_column()
    sha256: Mapped[str] = mapped_column(String(64))
    data: Mapped[bytes] = mapped_column(LargeBinary)

    owner: Mapped[ManifoldVersion] = relationship(back_populates="arrays")
