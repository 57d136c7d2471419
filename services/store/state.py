"""What the running app owns: the engine, the caches and the optional Zenoh session."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from services.store import compute, crud
from services.store.models import ManifoldVersion
from services.store.settings import StoreSettings
from shared import keys
from shared.messages import ManifoldAnnouncement

log = logging.getLogger("mm.store")


@dataclass
class StoreState:
    settings: StoreSettings
    engine: Engine
    bus: Any | None = None  # a zenoh.Session when MM_STORE_BUS is on
    models: compute.LRUCache = field(init=False)
    figures: compute.LRUCache = field(init=False)
    sessions: sessionmaker[Session] = field(init=False)
    alive_token: Any | None = None
    live: Any | None = None  # a shared.liveview.LiveView, made on the first /live request

    def __post_init__(self) -> None:
        self.models = compute.LRUCache(self.settings.cache_size)
        self.figures = compute.LRUCache(self.settings.cache_size * 2)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)

    # --- models -------------------------------------------------------------------
    def model_for(self, session: Session, row: ManifoldVersion) -> compute.Loaded:
        """The fitted model of a version, rebuilt from its verified arrays once and cached."""
        key = (row.manifold.name, row.version)

        def build() -> compute.Loaded:
            arrays = crud.load_arrays(session, row=row)
            return compute.rebuild(
                meta=row.model_meta,
                hyperparams=row.hyperparams,
                latent=arrays["latent"],
                postures=arrays["postures"],
                sequence_ids=row.sequence_ids or None,
            )

        return self.models.get_or_build(key, build)

    def forget(self, name: str, version: int) -> None:
        self.models.evict(lambda k: k == (name, version))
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
