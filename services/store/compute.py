"""Manifold computations the store answers: rebuild, evaluate, project, sweep.

No FastAPI here: functions take numpy arrays and the stored rows and raise
:class:`InvalidRequest` (-> 422) or :class:`Unsupported` (-> 409) with a short reason.

Latent conventions (docs/store.md): dim 0 is time (the phase of the movement,
periodic when the model says so), dim 1 is the cap radius in cm.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.errors import InputError, ManifoldsError

ARRAY_KEYS = ("X", "Y", "sequence_ids")  # stored apart (latent/postures blobs, JSON ids)


class InvalidRequest(InputError):
    """The request does not fit the manifold (shape, dimension, range); -> 422."""

    def __init__(self, message: str, loc: tuple[str | int, ...] = ("body",)):
        super().__init__(message, ".".join(str(p) for p in loc))
        self.loc = loc


class Unsupported(ManifoldsError):
    """The operation does not apply to this manifold (e.g. a trajectory of a 3-D latent space)."""


def ukr_class() -> Any:
    from shared.ukr import UKR

    return UKR


@dataclass(frozen=True)
class Loaded:
    """A version's fitted UKR and, for a 2-D latent space, its Manifold conventions."""

    ukr: Any
    manifold: Any | None  # shared.manifold.Manifold


def load_document(doc: dict[str, Any]) -> Loaded:
    """UKR (and Manifold when 2-D) from a model document; InvalidRequest if it is not valid."""
    # A document with conventions is a Manifold; so is a 2-D one (time, radius), whose
    # params may carry conventions version 1 (manifold.* keys).
    try:
        if "manifold" in doc or doc.get("n_components") == 2:
            from shared.manifold import Manifold

            manifold = Manifold.from_dict(doc)
            return Loaded(ukr=manifold.ukr, manifold=manifold)
        return Loaded(ukr=ukr_class().from_dict(doc), manifold=None)
    except (ValueError, TypeError, KeyError) as exc:
        raise InvalidRequest(f"model: {exc}", loc=("body", "model")) from None


# --- uploading -------------------------------------------------------------------
@dataclass(frozen=True)
class ParsedModel:
    loaded: Loaded
    latent: np.ndarray
    postures: np.ndarray
    sequence_ids: list[int] | None
    hyperparams: dict[str, Any]
    meta: dict[str, Any]


def parse_model_document(doc: dict[str, Any], *, max_samples: int) -> ParsedModel:
    """Rebuild the model from its document (so that only usable models are stored)."""
    for key, what in (("X", "latent point"), ("Y", "posture")):
        if len({len(row) for row in doc[key]}) != 1:
            raise InvalidRequest(f"model.{key}: every {what} must have the same dimension")
    X = np.asarray(doc["X"], dtype=np.float64)
    Y = np.asarray(doc["Y"], dtype=np.float64)
    if X.shape[0] != Y.shape[0]:
        raise InvalidRequest(
            f"model.X has {X.shape[0]} points but model.Y has {Y.shape[0]}: they must match"
        )
    if X.shape[0] > max_samples:
        raise InvalidRequest(f"model has {X.shape[0]} samples; this store accepts {max_samples}")
    seq = doc.get("sequence_ids")
    if seq is not None and len(seq) == 0:
        # An empty list says "no sequence ids" as null does (schema-valid, so accepted).
        doc = {**doc, "sequence_ids": None}
        seq = None
    if seq is not None and len(seq) != X.shape[0]:
        raise InvalidRequest(
            f"model.sequence_ids has {len(seq)} entries but there are {X.shape[0]} samples"
        )
    loaded = load_document(doc)
    latent = np.asarray(loaded.ukr.X_, dtype=np.float64)
    postures = np.asarray(loaded.ukr.Y_, dtype=np.float64)
    if not (np.all(np.isfinite(latent)) and np.all(np.isfinite(postures))):
        raise InvalidRequest("model: latent points and postures must be finite")
    fitted_seq = getattr(loaded.ukr, "sequence_ids_", None)
    sequence_ids = None if fitted_seq is None else [int(s) for s in np.asarray(fitted_seq)]
    meta = {k: v for k, v in doc.items() if k not in (*ARRAY_KEYS, "params")}
    return ParsedModel(
        loaded=loaded,
        latent=latent,
        postures=postures,
        sequence_ids=sequence_ids,
        hyperparams=dict(doc.get("params") or {}),
        meta=meta,
    )


def document(
    *,
    meta: Mapping[str, Any],
    hyperparams: Mapping[str, Any],
    latent: np.ndarray,
    postures: np.ndarray,
    sequence_ids: list[int] | None,
) -> dict[str, Any]:
    """The model document as uploaded, from what the store keeps of a version."""
    doc = dict(meta)
    doc["params"] = dict(hyperparams)
    doc["X"] = latent.tolist()
    doc["Y"] = postures.tolist()
    doc["sequence_ids"] = list(sequence_ids) if sequence_ids else None
    return doc


def rebuild(**stored: Any) -> Loaded:
    """The fitted model from what the store keeps of a version (see :func:`document`)."""
    return load_document(document(**stored))


# --- model facts -----------------------------------------------------------------------
def latent_extent(ukr: Any) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(ukr.X_, dtype=np.float64)
    lo = getattr(ukr, "latent_min_", None)
    hi = getattr(ukr, "latent_max_", None)
    lo = X.min(axis=0) if lo is None else np.asarray(lo, dtype=np.float64).reshape(-1)
    hi = X.max(axis=0) if hi is None else np.asarray(hi, dtype=np.float64).reshape(-1)
    return lo, hi


def time_period(ukr: Any) -> float | None:
    """The period of latent dim 0 when it is periodic (``UKR.periodic = {0: T}``), else None."""
    periodic = getattr(ukr, "periodic", None) or {}
    value = periodic.get(0, periodic.get("0")) if isinstance(periodic, Mapping) else None
    return float(value) if value is not None else None


def latent_dim(ukr: Any) -> int:
    return int(np.asarray(ukr.X_).shape[1])


def posture_dim(ukr: Any) -> int:
    return int(np.asarray(ukr.Y_).shape[1])


def radius_range(loaded: Loaded) -> tuple[float, float] | None:
    m = loaded.manifold
    return None if m is None or m.n_params != 1 else tuple(m.radius_range)


# --- evaluate / project / trajectory -------------------------------------------------------
def _finite_or_fail(arr: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        raise InvalidRequest(f"{what} is not finite there (points too far outside the manifold?)")
    return arr


def evaluate(loaded: Loaded, latent: list[list[float]]) -> np.ndarray:
    ukr = loaded.ukr
    X = _matrix(latent, latent_dim(ukr), "latent", "latent dimension")
    return _finite_or_fail(np.asarray(ukr.inverse_transform(X), dtype=np.float64), "the manifold")


def project(loaded: Loaded, postures: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    ukr = loaded.ukr
    Y = _matrix(postures, posture_dim(ukr), "postures", "posture dimension")
    X, residuals = ukr.transform(Y, return_residuals=True)
    X = np.asarray(X, dtype=np.float64).reshape(len(postures), -1)
    residuals = np.asarray(residuals, dtype=np.float64)
    if residuals.ndim == 2:  # per-joint residuals -> one error per posture
        residuals = np.linalg.norm(residuals, axis=1)
    _finite_or_fail(X, "the projection")
    _finite_or_fail(residuals, "the residual")
    return X, residuals.reshape(-1)


def _matrix(rows: list[list[float]], width: int, field: str, what: str) -> np.ndarray:
    for i, row in enumerate(rows):
        if len(row) != width:
            raise InvalidRequest(
                f"{field}[{i}] has {len(row)} values; this manifold's {what} is {width}",
                loc=("body", field, i),
            )
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), width)


@dataclass(frozen=True)
class Sweep:
    phase: np.ndarray
    latent: np.ndarray
    postures: np.ndarray


def trajectory(loaded: Loaded, *, radius: float | None, steps: int) -> Sweep:
    """Postures along time (dim 0) at a fixed radius [cm] (dim 1 via the radius map).

    Bounded time: phases 0..1 inclusive over the latent extent; periodic: k/steps (one period).
    """
    ukr, manifold = loaded.ukr, loaded.manifold
    q = latent_dim(ukr)
    if manifold is not None and manifold.n_params != 1:
        raise Unsupported(
            f"trajectory takes one radius; this manifold has {manifold.n_params} parameters "
            f"({', '.join(manifold.param_names)}): use /evaluate with latent points"
        )
    if manifold is not None:
        if radius is None:
            raise InvalidRequest("radius is required: latent dim 1 is the cap radius [cm]",
                             loc=("query", "radius"))  # fmt: skip
        lo, hi = manifold.radius_range
        if not (lo - 1e-9 <= radius <= hi + 1e-9):
            raise InvalidRequest(
                f"radius {radius} cm is outside the manifold's radii [{lo:.4g}, {hi:.4g}] cm",
                loc=("query", "radius"),
            )
        phase, postures = manifold.trajectory(radius, steps)
        latent = manifold.to_latent(phase, radius)
    elif q == 1:
        if radius is not None:
            raise InvalidRequest("this manifold has a 1-D latent space (time only): omit radius",
                             loc=("query", "radius"))  # fmt: skip
        lo, hi = latent_extent(ukr)
        period = time_period(ukr)
        if period is not None:
            phase = np.arange(steps) / steps
            latent = (phase * period).reshape(-1, 1)
        else:
            phase = np.linspace(0.0, 1.0, steps)
            latent = (lo[0] + phase * (hi[0] - lo[0])).reshape(-1, 1)
        postures = ukr.inverse_transform(latent)
    else:
        raise Unsupported(
            f"trajectory needs a latent space of time (dim 0) and radius (dim 1); this one has {q} dims"
        )
    postures = _finite_or_fail(np.asarray(postures, dtype=np.float64), "the manifold")
    return Sweep(
        phase=np.asarray(phase, float), latent=np.asarray(latent, float), postures=postures
    )


def grid_radii(manifold: Any, max_training_radii: int = 12) -> np.ndarray:
    """Rows of Fig. 4 [cm]: the training radii with the intermediate ones in between."""
    X = np.asarray(manifold.ukr.X_, dtype=np.float64)
    values = np.unique(np.round(np.asarray(manifold.latent_to_radius(X[:, 1])), 6))
    if 2 <= len(values) <= max_training_radii:
        mids = (values[:-1] + values[1:]) / 2
        return np.sort(np.concatenate([values, mids]))
    lo, hi = manifold.radius_range
    return np.linspace(lo, hi, 9)


GRID_PHASES = np.linspace(0.0, 1.0, 11)  # t = 0 %, 10 %, ..., 100 %


# --- a small thread-safe LRU cache ---------------------------------------------------------
class LRUCache:
    """Values built once per key (concurrent callers for one key wait for the first)."""

    def __init__(self, size: int):
        self.size = size
        self._data: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self._building: dict[Hashable, threading.Lock] = {}

    def get_or_build(self, key: Hashable, build: Callable[[], Any]) -> Any:
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
            key_lock = self._building.setdefault(key, threading.Lock())
        with key_lock:
            with self._lock:
                if key in self._data:
                    return self._data[key]
            try:
                value = build()
            except BaseException:
                with self._lock:  # a failed build leaves nothing behind
                    if self._building.get(key) is key_lock:
                        del self._building[key]
                raise
            with self._lock:
                self._data[key] = value
                self._data.move_to_end(key)
                while len(self._data) > self.size:
                    self._data.popitem(last=False)
                if self._building.get(key) is key_lock:
                    del self._building[key]
            return value

    def evict(self, match: Callable[[Hashable], bool]) -> None:
        with self._lock:
            for key in [k for k in self._data if match(k)]:
                del self._data[key]

    def __len__(self) -> int:
        return len(self._data)
