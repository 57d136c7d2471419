"""Data access: keyword-only functions taking a SQLAlchemy ``Session``.

Routes turn ``None`` results into 404s; these functions never raise HTTP errors.
An upload is one transaction: the manifold's counter, the version row and its
array rows are committed together or not at all.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.store.models import Manifold, ManifoldVersion, VersionArray, utcnow
from shared.errors import OperationError

log = logging.getLogger("mm.store.crud")

ARRAY_DTYPE = np.dtype("<f8")
ROLES = ("latent", "postures")


class CorruptArrayError(OperationError):
    """A stored array fails its checksum, or its dtype or shape is not the version's."""

    def __init__(
        self,
        message: str,
        *,
        name: str | None = None,
        version: int | None = None,
        array: str | None = None,
    ):
        super().__init__(message)
        self.name = name
        self.version = version
        self.array = array


@dataclass(frozen=True)
class NewVersion:
    """What an upload stores, already validated."""

    task: str
    method: str
    hyperparams: dict[str, Any]
    model_meta: dict[str, Any]
    metrics: dict[str, float]
    sequence_ids: list[int] | None
    latent: np.ndarray
    postures: np.ndarray


def checksum(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def array_checksum(array: np.ndarray) -> str:
    """SHA-256 of an array's bytes as the store writes them (little-endian float64)."""
    return checksum(np.ascontiguousarray(array, dtype=ARRAY_DTYPE).tobytes())


def encode_array(role: str, array: np.ndarray) -> VersionArray:
    arr = np.ascontiguousarray(array, dtype=ARRAY_DTYPE)
    data = arr.tobytes()
    return VersionArray(
        role=role, dtype=ARRAY_DTYPE.str, shape=list(arr.shape), sha256=checksum(data), data=data
    )


def decode_array(
    row: VersionArray, *, where: str, expected: tuple[int, ...] | None = None
) -> np.ndarray:
    """The stored array, after checking its checksum, dtype and size; CorruptArrayError if not.

    ``expected``: the shape the version records for it. The checksum covers the bytes only,
    so without it a recorded shape of the same size (transposed, say) would go unnoticed.
    """
    data = bytes(row.data)
    actual = checksum(data)
    if actual != row.sha256:
        raise CorruptArrayError(
            f"stored array {row.role!r} of {where} fails its SHA-256 checksum "
            f"(expected {row.sha256[:12]}..., got {actual[:12]}...): the data is corrupted"
        )
    if row.dtype != ARRAY_DTYPE.str:  # every array is written as <f8: another would misread it
        raise CorruptArrayError(
            f"stored array {row.role!r} of {where} has dtype {row.dtype!r}, not {ARRAY_DTYPE.str!r}"
        )
    shape = tuple(int(s) for s in row.shape)
    size = int(np.prod(shape)) * ARRAY_DTYPE.itemsize
    if len(data) != size:
        raise CorruptArrayError(
            f"stored array {row.role!r} of {where} has {len(data)} bytes, "
            f"not the {size} that shape {shape} needs"
        )
    if expected is not None and shape != tuple(expected):
        raise CorruptArrayError(
            f"stored array {row.role!r} of {where} has shape {shape}, "
            f"not {tuple(expected)} as recorded for the version"
        )
    arr = np.frombuffer(data, dtype=ARRAY_DTYPE).reshape(shape).astype(np.float64)
    arr.setflags(write=False)
    return arr


# --- writing ---------------------------------------------------------------------
def _next_version_number(session: Session, *, name: str) -> tuple[int, int]:
    """(manifold id, new version number): the manifold row is created if needed.

    The first statement of the transaction is a write, so SQLite takes its write
    lock before reading anything and PostgreSQL locks the row: concurrent uploads
    of one name get consecutive numbers instead of a conflict.
    """
    dialect = session.get_bind().dialect.name
    insert = {"sqlite": sqlite_insert, "postgresql": pg_insert}.get(dialect)
    if insert is not None:
        session.execute(
            insert(Manifold)
            .values(name=name, last_version=0, created_at=utcnow())
            .on_conflict_do_nothing(index_elements=["name"])
        )
    elif session.scalars(select(Manifold.id).where(Manifold.name == name)).first() is None:
        session.add(Manifold(name=name, last_version=0))
        session.flush()
    manifold_id, number = session.execute(
        update(Manifold)
        .where(Manifold.name == name)
        .values(last_version=Manifold.last_version + 1)
        .returning(Manifold.id, Manifold.last_version)
    ).one()
    return int(manifold_id), int(number)


class IdempotencyConflict(OperationError):
    """An Idempotency-Key already names a version uploaded with a different body (-> 409)."""


@dataclass(frozen=True)
class Upload:
    """What ``create_version`` did: the version, and False when a retry found it stored."""

    row: ManifoldVersion
    created: bool


def find_by_key(session: Session, *, name: str, key: str) -> ManifoldVersion | None:
    stmt = (
        select(ManifoldVersion)
        .join(Manifold)
        .where(Manifold.name == name, ManifoldVersion.idempotency_key == key)
    )
    return session.scalars(stmt).first()


def _replay(session: Session, *, name: str, key: str, request_sha256: str | None) -> Upload:
    """The version stored under ``key`` (the transaction that found it is rolled back)."""
    session.rollback()
    row = find_by_key(session, name=name, key=key)
    if row is None:  # deleted meanwhile: cannot happen under the manifold's lock; say so
        raise IdempotencyConflict(f"Idempotency-Key {key!r} of {name!r}: version vanished")
    if request_sha256 is not None and row.request_sha256 not in (None, request_sha256):
        raise IdempotencyConflict(
            f"Idempotency-Key {key!r} already stored version {row.version} of {name!r} "
            "with a different request body: use a new key for a new upload"
        )
    return Upload(row=row, created=False)


def create_version(
    session: Session, *, name: str, new: NewVersion, commit_delay_s: float = 0.0
) -> ManifoldVersion:
    """Store a new immutable version of ``name`` (created if new) and commit it."""
    return upload_version(session, name=name, new=new, commit_delay_s=commit_delay_s).row


def upload_version(
    session: Session,
    *,
    name: str,
    new: NewVersion,
    idempotency_key: str | None = None,
    request_sha256: str | None = None,
    commit_delay_s: float = 0.0,
) -> Upload:
    """Store a new immutable version of ``name`` (created if new) and commit it.

    With ``idempotency_key``, an upload that finds a version stored under the same key
    (a retry of an upload whose answer was lost) creates nothing and returns that version.
    The lookup runs after the manifold's lock is taken, so a retry that races the
    original waits for its commit and then finds it; the unique index backs this up.
    """
    try:
        manifold_id, number = _next_version_number(session, name=name)
        if (
            idempotency_key is not None
            and find_by_key(session, name=name, key=idempotency_key) is not None
        ):
            return _replay(session, name=name, key=idempotency_key, request_sha256=request_sha256)
        row = ManifoldVersion(
            manifold_id=manifold_id,
            version=number,
            task=new.task,
            method=new.method,
            hyperparams=new.hyperparams,
            model_meta=new.model_meta,
            metrics=new.metrics,
            sequence_ids=new.sequence_ids if new.sequence_ids is not None else [],
            n_samples=int(new.latent.shape[0]),
            latent_dim=int(new.latent.shape[1]),
            posture_dim=int(new.postures.shape[1]),
            idempotency_key=idempotency_key,
            request_sha256=request_sha256 if idempotency_key is not None else None,
            arrays=[encode_array("latent", new.latent), encode_array("postures", new.postures)],
        )
        session.add(row)
        session.flush()
        if commit_delay_s > 0:
            # Test-only hook (MM_STORE_TEST_COMMIT_DELAY_S): the transaction is open.
            log.warning(
                "test hook: holding upload of %s v%d open for %.1f s before commit",
                name,
                number,
                commit_delay_s,
            )
            time.sleep(commit_delay_s)
        session.commit()
    except IntegrityError:
        if idempotency_key is None:
            session.rollback()
            raise
        return _replay(session, name=name, key=idempotency_key, request_sha256=request_sha256)
    except BaseException:
        session.rollback()
        raise
    session.refresh(row)
    return Upload(row=row, created=True)


def delete_version(session: Session, *, name: str, version: int) -> bool:
    """Delete one version (and its arrays); False if it does not exist."""
    row = get_version(session, name=name, version=version)
    if row is None:
        return False
    session.delete(row)
    session.commit()
    return True


# --- reading ---------------------------------------------------------------------
def get_version(
    session: Session, *, name: str, version: int | None = None
) -> ManifoldVersion | None:
    """A version of ``name`` (the latest when ``version`` is None)."""
    stmt = select(ManifoldVersion).join(Manifold).where(Manifold.name == name)
    if version is None:
        stmt = stmt.order_by(ManifoldVersion.version.desc()).limit(1)
    else:
        stmt = stmt.where(ManifoldVersion.version == version)
    return session.scalars(stmt).first()


def list_version_numbers(session: Session, *, manifold_id: int) -> list[int]:
    stmt = (
        select(ManifoldVersion.version)
        .where(ManifoldVersion.manifold_id == manifold_id)
        .order_by(ManifoldVersion.version)
    )
    return list(session.scalars(stmt))


def list_latest(
    session: Session, *, task: str | None = None, offset: int = 0, limit: int = 50
) -> tuple[list[tuple[ManifoldVersion, list[int]]], int]:
    """The latest version of each manifold (by name), filtered by its task; and the total."""
    latest = (
        select(ManifoldVersion.manifold_id, func.max(ManifoldVersion.version).label("v"))
        .group_by(ManifoldVersion.manifold_id)
        .subquery()
    )
    base = (
        select(ManifoldVersion)
        .join(
            latest,
            (ManifoldVersion.manifold_id == latest.c.manifold_id)
            & (ManifoldVersion.version == latest.c.v),
        )
        .join(Manifold)
    )
    if task is not None:
        base = base.where(ManifoldVersion.task == task)
    total = session.scalar(select(func.count()).select_from(base.subquery())) or 0
    rows = list(session.scalars(base.order_by(Manifold.name).offset(offset).limit(limit)))
    numbers: dict[int, list[int]] = {}
    if rows:
        stmt = (
            select(ManifoldVersion.manifold_id, ManifoldVersion.version)
            .where(ManifoldVersion.manifold_id.in_([r.manifold_id for r in rows]))
            .order_by(ManifoldVersion.version)
        )
        for manifold_id, number in session.execute(stmt):
            numbers.setdefault(manifold_id, []).append(number)
    return [(r, numbers.get(r.manifold_id, [r.version])) for r in rows], int(total)


def count_manifolds(session: Session) -> int:
    stmt = select(func.count(func.distinct(ManifoldVersion.manifold_id)))
    return int(session.scalar(stmt) or 0)


def load_arrays(session: Session, *, row: ManifoldVersion) -> dict[str, np.ndarray]:
    """``{"latent": (n, q), "postures": (n, D)}``, checksums verified (CorruptArrayError)."""
    return load_verified(session, row=row)[0]


def load_verified(
    session: Session, *, row: ManifoldVersion
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """(arrays, their SHA-256 as just computed from the bytes read and checked against the
    stored ones); CorruptArrayError when an array is missing or does not check."""
    stmt = select(VersionArray).where(VersionArray.version_id == row.id)
    found = {a.role: a for a in session.scalars(stmt)}
    name, number = row.manifold.name, row.version
    where = f"manifold {name!r} version {number}"
    missing = [role for role in ROLES if role not in found]
    if missing:
        raise CorruptArrayError(
            f"{where} has no stored {', '.join(missing)} array",
            name=name,
            version=number,
            array=missing[0],
        )
    shapes = {
        "latent": (row.n_samples, row.latent_dim),
        "postures": (row.n_samples, row.posture_dim),
    }
    arrays = {}
    for role in ROLES:
        try:
            arrays[role] = decode_array(found[role], where=where, expected=shapes[role])
        except CorruptArrayError as exc:
            raise CorruptArrayError(str(exc), name=name, version=number, array=role) from None
    return arrays, {role: found[role].sha256 for role in ROLES}


def checksums(session: Session, *, row: ManifoldVersion) -> dict[str, str]:
    stmt = select(VersionArray.role, VersionArray.sha256).where(VersionArray.version_id == row.id)
    return dict(session.execute(stmt).all())
