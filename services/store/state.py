"""What the running app owns: the engine, the caches and the optional Zenoh session."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import HTTPException, status
from sqlalchemy import Engine
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from services.store import compute, crud, db
from services.store.models import ManifoldVersion
from services.store.settings import StoreSettings
from shared import keys
from shared.messages import ManifoldAnnouncement

log = logging.getLogger("mm.store")


def model_key(name: str, version: int, sha256: dict[str, str]) -> tuple:
    """A model's cache key: the version and the SHA-256 of its arrays' bytes."""
    return (name, version, *(sha256[role] for role in crud.ROLES))


@dataclass
class StoreState:
    settings: StoreSettings
    engine: Engine
    bus: Any | None = None  # a zenoh.Session when MM_STORE_BUS is on
    models: compute.LRUCache = field(init=False)
    figures: compute.LRUCache = field(init=False)
    sessions: sessionmaker[Session] = field(init=False)
    identity: tuple | None = None  # db.database_identity() at start-up
    alive_token: Any | None = None
    live: Any | None = None  # a shared.liveview.LiveView, made on the first /live request

    def __post_init__(self) -> None:
        self.models = compute.LRUCache(self.settings.cache_size)
        self.figures = compute.LRUCache(self.settings.cache_size * 2)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)

    # --- the database -----------------------------------------------------------------
    def database_problem(self) -> str | None:
        """None while the database is the one opened at start-up, else what changed."""
        try:
            now = db.database_identity(self.engine)
        except FileNotFoundError:
            return f"the database file {db.sqlite_path(self.engine)} is gone (deleted?)"
        except (OSError, SQLAlchemyError) as exc:
            return f"the database does not answer: {type(exc).__name__}"
        if self.identity is not None and now != self.identity:
            what = "file" if now[0] == "sqlite" else "database"
            return f"the database {what} was replaced since start-up ({self.identity} -> {now})"
        return None

    def require_database(self) -> None:
        """503 unless the database is the one opened (checked before every write)."""
        problem = self.database_problem()
        if problem is not None:
            log.error("database check failed: %s", problem)
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE, f"database unavailable: {problem}"
            )

    # --- models -------------------------------------------------------------------
    def model_for(self, session: Session, row: ManifoldVersion) -> compute.Loaded:
        """The fitted model of a version, from arrays verified on this very read."""
        return self.verified(session, row)[1]

    def verified(
        self, session: Session, row: ManifoldVersion
    ) -> tuple[dict[str, np.ndarray], compute.Loaded]:
        """(arrays, model): the arrays are read and checked against their checksums on every
        call (CorruptArrayError); the model rebuilt from them is cached under those checksums,
        so a cached model is only ever served for bytes that were just verified."""
        arrays, sha256 = crud.load_verified(session, row=row)
        key = model_key(row.manifold.name, row.version, sha256)

        def build() -> compute.Loaded:
            return compute.rebuild(
                meta=row.model_meta,
                hyperparams=row.hyperparams,
                latent=arrays["latent"],
                postures=arrays["postures"],
                sequence_ids=row.sequence_ids or None,
            )

        return arrays, self.models.get_or_build(key, build)

    def remember(self, name: str, version: int, loaded: compute.Loaded) -> None:
        """Cache the model of a version just uploaded (under its arrays' checksums)."""
        sha256 = {
            "latent": crud.array_checksum(loaded.ukr.X_),
            "postures": crud.array_checksum(loaded.ukr.Y_),
        }
        self.models.get_or_build(model_key(name, version, sha256), lambda: loaded)

    def forget(self, name: str, version: int) -> None:
        self.models.evict(lambda k: k[:2] == (name, version))
        self.figures.evict(lambda k: k[:2] == (name, version))

    # --- live view --------------------------------------------------------------------
    def live_view(self) -> Any:
        """The live view of ``live_hand`` (made and started on first use)."""
        from shared.liveview import LiveView
        from shared.liveview.http import LiveViewUnavailable

        if self.bus is None:
            raise LiveViewUnavailable(
                "the store runs without a bus (MM_STORE_BUS=false): no live view; "
                "run `manifolds view` instead"
            )
        if self.live is None:
            self.live = LiveView(self.bus, self.settings.live_hand).start()
        return self.live

    def close_live_view(self) -> None:
        if self.live is not None:
            self.live.close()
            self.live = None

    # --- bus --------------------------------------------------------------------------
    def announce(self, row: ManifoldVersion) -> None:
        """Publish ``mm/store/manifolds/<name>`` (after the version's commit)."""
        if self.bus is None:
            return
        from shared.bus import put_json

        message = ManifoldAnnouncement(
            name=row.manifold.name, version=row.version, task=row.task, method=row.method
        )
        try:
            put_json(self.bus, keys.store_manifold(message.name), message)
        except Exception as exc:  # noqa: BLE001 - the version is stored; say so and go on
            log.warning("could not announce %s v%d on the bus: %s", message.name, row.version, exc)
