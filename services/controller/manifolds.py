"""The controller's manifold cache: fetched from the store once, evaluated locally.

A new version announced by the store (``mm/store/manifolds/<name>``) marks the
cached copy stale; the next turn fetches it. If the store is down, a cached
copy (stale or not) is used, with a warning; with none, the turn fails clearly.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

from services.controller.grasp_phases import GraspPhases, find_grasp_phases
from shared.errors import UnavailableError
from shared.manifold import Manifold, ManifoldError
from shared.store_client import StoreClient, StoreError, StoreNotFound, StoreUnavailable

log = logging.getLogger("mm.controller")


class ManifoldUnavailable(UnavailableError):
    pass


@dataclass
class CachedManifold:
    name: str
    version: int
    manifold: Manifold
    phases: GraspPhases
    stale: bool = False


class ManifoldCache:
    def __init__(self, client_factory: Callable[[], StoreClient]) -> None:
        self._client_factory = client_factory
        self._lock = threading.Lock()
        self._cache: dict[str, CachedManifold] = {}

    def invalidate(self, name: str, version: int | None = None) -> None:
        with self._lock:
            cached = self._cache.get(name)
            if cached is not None and (version is None or version != cached.version):
                cached.stale = True
                log.info("manifold %s: version %s announced, will reload", name, version)

    def get(self, name: str) -> CachedManifold:
        with self._lock:
            cached = self._cache.get(name)
        if cached is not None and not cached.stale:
            return cached
        try:
            with self._client_factory() as client:
                manifold, version = client.load_manifold(name)
        except ManifoldError as exc:
            raise ManifoldUnavailable(f"manifold {name!r} cannot be used: {exc}") from None
        except StoreNotFound:
            raise ManifoldUnavailable(f"the store has no manifold named {name!r}") from None
        except (StoreUnavailable, StoreError) as exc:
            if cached is not None:
                log.warning(
                    "store unavailable (%s): using cached %s v%d", exc, name, cached.version
                )
                return cached
            raise ManifoldUnavailable(f"{exc}; and no cached copy of {name!r}") from None
        lo, hi = manifold.radius_range
        phases = find_grasp_phases(manifold)
        entry = CachedManifold(name, version, manifold, phases)
        with self._lock:
            self._cache[name] = entry
        log.info(
            "manifold %s v%d loaded (%s, %d samples, radii %.2f-%.2f cm; pre-grasp %.0f %%, "
            "contact %.0f %%)",
            name, version, manifold.method, manifold.n_samples, lo, hi,
            100 * phases.pre, 100 * phases.contact,
        )  # fmt: skip
        return entry
