"""Backing up and restoring the store: one archive file, any backend to any backend.

The archive is a zip file: ``manifest.json`` (format, counts, the schema revision),
``manifolds.json`` and ``versions.json`` (every row, as JSON) and one raw
little-endian float64 file per stored array (``arrays/<n>-<role>.f8``). Every array's
SHA-256 is checked when it is read for the backup and again when it is restored, so a
backup never carries corrupt data unnoticed and a restore gives the same versions,
numbers, checksums and bytes. Restoring needs an empty database (migrated to the
latest revision first); it is one transaction.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session

from services.store import crud
from services.store.db import upgrade
from services.store.models import Manifold, ManifoldVersion, VersionArray
from shared.errors import InputError, OperationError

FORMAT = "mm-store-backup"
FORMAT_VERSION = 1
VERSION_FIELDS = (
    "version",
    "task",
    "method",
    "hyperparams",
    "model_meta",
    "metrics",
    "sequence_ids",
    "n_samples",
    "latent_dim",
    "posture_dim",
    "idempotency_key",
    "request_sha256",
)


class BackupError(OperationError):
    """The backup or restore cannot be done (corrupt data, not empty, a bad archive)."""


@dataclass(frozen=True)
class Summary:
    manifolds: int
    versions: int
    array_bytes: int

    def __str__(self) -> str:
        return (
            f"{self.manifolds} manifold(s), {self.versions} version(s), "
            f"{self.array_bytes} bytes of arrays"
        )


def _iso(value: datetime) -> str:
    return (value if value.tzinfo else value.replace(tzinfo=UTC)).isoformat()


def _revision(session: Session) -> str | None:
    try:
        return session.execute(text("select version_num from alembic_version")).scalar()
    except Exception:  # noqa: BLE001 - an unmigrated database has no revision
        return None


def backup(engine: Engine, path: Path) -> Summary:
    """Write every manifold, version and array of ``engine`` to the archive ``path``.

    One read transaction (REPEATABLE READ on PostgreSQL, a WAL snapshot on SQLite), so
    the archive is consistent while the store keeps serving; written to a temporary
    file and renamed, so ``path`` is either the old file or a complete archive.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    bind = (
        engine.execution_options(isolation_level="REPEATABLE READ")
        if (engine.dialect.name == "postgresql")
        else engine
    )
    manifolds: list[dict[str, Any]] = []
    versions: list[dict[str, Any]] = []
    total = 0
    try:
        with Session(bind) as session, session.begin(), zipfile.ZipFile(tmp, "w") as archive:
            revision = _revision(session)
            for m in session.scalars(select(Manifold).order_by(Manifold.name)):
                manifolds.append(
                    {
                        "name": m.name,
                        "last_version": m.last_version,
                        "created_at": _iso(m.created_at),
                    }
                )
            rows = session.scalars(
                select(ManifoldVersion)
                .join(Manifold)
                .order_by(Manifold.name, ManifoldVersion.version)
            )
            for n, row in enumerate(rows):
                entry: dict[str, Any] = {
                    "name": row.manifold.name,
                    "created_at": _iso(row.created_at),
                }
                entry.update({f: getattr(row, f) for f in VERSION_FIELDS})
                entry["arrays"] = []
                found = session.scalars(
                    select(VersionArray).where(VersionArray.version_id == row.id)
                )
                for array in sorted(found, key=lambda a: a.role):
                    data = bytes(array.data)
                    if crud.checksum(data) != array.sha256:
                        raise BackupError(
                            f"stored array {array.role!r} of manifold {row.manifold.name!r} "
                            f"version {row.version} fails its SHA-256 checksum: not backed up "
                            "(restore that version from an older backup, or delete it)"
                        )
                    member = f"arrays/{n}-{array.role}.f8"
                    archive.writestr(member, data, compress_type=zipfile.ZIP_STORED)
                    total += len(data)
                    entry["arrays"].append(
                        {
                            "role": array.role,
                            "dtype": array.dtype,
                            "shape": list(array.shape),
                            "sha256": array.sha256,
                            "file": member,
                        }  # fmt: skip
                    )
                versions.append(entry)
            summary = Summary(len(manifolds), len(versions), total)
            manifest = {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "created_at": datetime.now(UTC).isoformat(),
                "source_database": engine.dialect.name,
                "schema_revision": revision,
                "manifolds": summary.manifolds,
                "versions": summary.versions,
                "array_bytes": summary.array_bytes,
            }
            for name, doc in (("manifolds.json", manifolds), ("versions.json", versions),
                              ("manifest.json", manifest)):  # fmt: skip
                archive.writestr(
                    name, json.dumps(doc, indent=1), compress_type=zipfile.ZIP_DEFLATED
                )
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return summary


def _read_archive(path: Path) -> tuple[zipfile.ZipFile, dict[str, Any]]:
    try:
        archive = zipfile.ZipFile(path)
        manifest = json.loads(archive.read("manifest.json"))
    except FileNotFoundError:
        raise InputError(f"no backup file {path}", "FILE") from None
    except (zipfile.BadZipFile, KeyError, ValueError) as exc:
        raise InputError(f"{path} is not a store backup: {exc}", "FILE") from None
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        archive.close()
        raise InputError(
            f"{path} is not a store backup of format {FORMAT} {FORMAT_VERSION} "
            f"(found {manifest.get('format')!r} {manifest.get('format_version')!r})",
            "FILE",
        )
    return archive, manifest


def restore(engine: Engine, path: Path) -> Summary:
    """Restore the archive ``path`` into the (empty) database of ``engine``, in one transaction."""
    archive, manifest = _read_archive(Path(path))
    with archive:
        manifolds = json.loads(archive.read("manifolds.json"))
        versions = json.loads(archive.read("versions.json"))
        if manifest.get("versions") != len(versions):
            raise BackupError(
                f"{path}: the manifest counts {manifest.get('versions')} versions, "
                f"the archive holds {len(versions)}: the backup file is damaged"
            )
        upgrade(engine)
        total = 0
        with Session(engine) as session, session.begin():
            present = session.scalar(select(func.count()).select_from(Manifold)) or 0
            if present:
                raise BackupError(
                    f"the database already holds {present} manifold(s): restore into an "
                    "empty database (a new SQLite file, or a new PostgreSQL database)"
                )
            ids: dict[str, Manifold] = {}
            for m in manifolds:
                row = Manifold(name=m["name"], last_version=int(m["last_version"]),
                               created_at=datetime.fromisoformat(m["created_at"]))  # fmt: skip
                session.add(row)
                ids[m["name"]] = row
            session.flush()
            for v in versions:
                arrays = []
                for a in v["arrays"]:
                    data = archive.read(a["file"])
                    if crud.checksum(data) != a["sha256"]:
                        raise BackupError(
                            f"{path}: array {a['role']!r} of {v['name']!r} version {v['version']} "
                            "fails its SHA-256 checksum: the backup file is damaged"
                        )
                    total += len(data)
                    arrays.append(VersionArray(role=a["role"], dtype=a["dtype"], shape=a["shape"],
                                               sha256=a["sha256"], data=data))  # fmt: skip
                session.add(
                    ManifoldVersion(
                        manifold_id=ids[v["name"]].id,
                        created_at=datetime.fromisoformat(v["created_at"]),
                        arrays=arrays,
                        **{f: v.get(f) for f in VERSION_FIELDS},
                    )
                )
                session.flush()
    return Summary(len(manifolds), len(versions), total)
