"""Serialisation of fitted :class:`~shared.ukr.UKR` models (format ``mm-ukr``, version 1).

Two representations of the same content (see ``docs/ukr.md``):

* :func:`to_dict` / :func:`from_dict`: a dict of plain lists, floats, ints and strings,
  ready for ``json.dumps``;
* :func:`save` / :func:`load` (:func:`to_bytes` / :func:`from_bytes` in memory): one
  ``.npz`` archive holding the arrays ``X``, ``Y``, ``objective_history`` (and
  ``sequence_ids`` when present) in binary, plus ``header``, the UTF-8 JSON of every
  other entry, stored as a ``uint8`` array (no pickle anywhere).

Only the training data, the latent positions and the hyper-parameters are stored;
everything the mapping derives from them is recomputed on load, by the same code, so
predictions of a loaded model are bit-identical to those of the original.
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
import zlib
from typing import Any

import numpy as np

from shared.util import atomic_write_bytes

from ._exceptions import UKRFormatError

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "from_bytes", "from_dict", "load", "save"]

FORMAT_NAME = "mm-ukr"
FORMAT_VERSION = 1

_ARRAYS = ("X", "Y", "sequence_ids", "objective_history")
_HEADER_KEYS = (
    "format",
    "format_version",
    "params",
    "n_features_in",
    "n_components",
    "latent_min",
    "latent_max",
    "periodic_width",
    "n_iter",
    "objective",
    "cv_error",
)
_KEYS = _HEADER_KEYS + _ARRAYS
_ZIP_MAGIC = b"PK\x03\x04"


def _fitted(model):
    return model._fitted_mapping()


# ---------------------------------------------------------------------------------------
# Hyper-parameters <-> JSON
# ---------------------------------------------------------------------------------------
def _params_to_json(params: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in params.items():
        if isinstance(value, dict):
            value = {str(int(k)): (None if v is None else float(v)) for k, v in value.items()}
        elif name.endswith("_dims") and value is not None:
            value = [int(v) for v in value]
        elif name == "random_state" and not (value is None or isinstance(value, int)):
            value = None  # a Generator cannot be stored; only init="random" uses it
        elif isinstance(value, np.integer):
            value = int(value)
        elif isinstance(value, np.floating):
            value = float(value)
        out[name] = value
    return out


def _int_key_map(value: Any, name: str, *, allow_none: bool = False) -> dict[int, Any]:
    if not isinstance(value, dict):
        raise UKRFormatError(f"{name} must be an object, got {type(value).__name__}")
    try:
        return {int(k): (None if v is None and allow_none else float(v)) for k, v in value.items()}
    except (TypeError, ValueError) as exc:
        raise UKRFormatError(f"{name} must map integer dimensions to numbers: {exc}") from None


def _params_from_json(params: Any, cls) -> dict[str, Any]:
    if not isinstance(params, dict):
        raise UKRFormatError("params must be an object")
    expected = set(cls._get_param_names())
    missing, unknown = sorted(expected - set(params)), sorted(set(params) - expected)
    if missing or unknown:
        raise UKRFormatError(f"params: missing {missing}, unknown {unknown}")
    out = dict(params)
    for name in ("periodic", "periodic_width"):
        if isinstance(out[name], dict):
            out[name] = _int_key_map(out[name], f"params.{name}", allow_none=True)
    for name in ("order_dims", "constancy_dims", "fixed_dims"):
        if isinstance(out[name], list):
            out[name] = tuple(out[name])
    return out


# ---------------------------------------------------------------------------------------
# Validation of stored content
# ---------------------------------------------------------------------------------------
def _array(value: Any, name: str, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise UKRFormatError(f"{name} must be a numeric array: {exc}") from None
    if arr.ndim != ndim:
        raise UKRFormatError(f"{name} must be a {ndim}-D array, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise UKRFormatError(f"{name} contains NaN or infinite values")
    return arr


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise UKRFormatError(f"{name} must be an int, got {value!r}")
    return int(value)


def _float(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise UKRFormatError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise UKRFormatError(f"{name} must be finite, got {value!r}")
    return float(value)


def _build(content: dict[str, Any], cls):
    """Validate the stored entries and return a fitted model."""
    if not isinstance(content, dict):
        raise UKRFormatError(f"a {FORMAT_NAME} model must be an object/dict")
    if content.get("format") != FORMAT_NAME:
        raise UKRFormatError(f"not a {FORMAT_NAME} model (format={content.get('format')!r})")
    version = content.get("format_version")
    if version != FORMAT_VERSION:
        raise UKRFormatError(
            f"unsupported format_version {version!r}; this library reads version {FORMAT_VERSION}"
        )
    missing = [k for k in _KEYS if k not in content]
    if missing:
        raise UKRFormatError(f"missing entries: {missing}")
    model = cls(**_params_from_json(content["params"], cls))
    try:
        model._validate_params()
    except ValueError as exc:
        raise UKRFormatError(f"invalid params: {exc}") from None
    q, d = (
        _int(content["n_components"], "n_components"),
        _int(content["n_features_in"], "n_features_in"),
    )
    X = _array(content["X"], "X", 2)
    Y = _array(content["Y"], "Y", 2)
    n = X.shape[0]
    if X.shape != (n, q) or Y.shape != (n, d) or n < 2:
        raise UKRFormatError(
            f"X {X.shape} and Y {Y.shape} do not match n_components={q}, n_features_in={d}"
        )
    ids = content["sequence_ids"]
    if ids is not None:
        ids_arr = np.asarray(ids)
        if ids_arr.shape != (n,) or not np.issubdtype(ids_arr.dtype, np.integer):
            raise UKRFormatError(f"sequence_ids must be {n} integers or null")
        ids = ids_arr.astype(np.int64)
    history = _array(content["objective_history"], "objective_history", 1)
    widths = _int_key_map(content["periodic_width"], "periodic_width")
    periodic = model.periodic or {}
    if set(widths) != set(periodic) or any(
        not (w > 0 and math.isfinite(w)) for w in widths.values()
    ):
        raise UKRFormatError(f"periodic_width {widths} does not match periodic {periodic}")
    try:
        model._set_fitted(
            X=X,
            Y=Y,
            sequence_ids=ids,
            periodic_width=widths,
            n_iter=_int(content["n_iter"], "n_iter"),
            objective=_float(content["objective"], "objective"),
            cv_error=_float(content["cv_error"], "cv_error"),
            history=history,
        )
    except UKRFormatError:
        raise
    except ValueError as exc:
        raise UKRFormatError(f"inconsistent model: {exc}") from None
    for name in ("latent_min", "latent_max"):
        stored = _array(content[name], name, 1)
        if not np.array_equal(stored, getattr(model, name + "_")):
            raise UKRFormatError(f"{name} does not match the stored latent positions")
    return model


def _default_cls(cls):
    if cls is None:
        from ._estimator import UKR

        return UKR
    return cls


# ---------------------------------------------------------------------------------------
# dict / JSON
# ---------------------------------------------------------------------------------------
def _header(model) -> dict[str, Any]:
    _fitted(model)
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "params": _params_to_json(model._fitted_params),  # as they were at fit time
        "n_features_in": int(model.n_features_in_),
        "n_components": int(model.n_components_),
        "latent_min": model.latent_min_.tolist(),
        "latent_max": model.latent_max_.tolist(),
        "periodic_width": {str(k): float(v) for k, v in model.periodic_width_.items()},
        "n_iter": int(model.n_iter_),
        "objective": float(model.objective_),
        "cv_error": float(model.cv_error_),
    }


def to_dict(model) -> dict[str, Any]:
    """Return the fitted ``model`` as a JSON-able dict (see module docstring)."""
    out = _header(model)
    out["X"] = model.X_.tolist()
    out["Y"] = model.Y_.tolist()
    out["sequence_ids"] = None if model.sequence_ids_ is None else model.sequence_ids_.tolist()
    out["objective_history"] = model.objective_history_.tolist()
    return out


def from_dict(data: dict[str, Any], cls=None):
    """Rebuild a fitted model from :func:`to_dict` output (or its JSON round trip)."""
    return _build(data, _default_cls(cls))


# ---------------------------------------------------------------------------------------
# .npz file / bytes
# ---------------------------------------------------------------------------------------
def to_bytes(model) -> bytes:
    """Return the ``.npz`` archive of the fitted ``model`` as bytes."""
    header = json.dumps(_header(model), allow_nan=False).encode("utf-8")
    arrays = {
        "header": np.frombuffer(header, dtype=np.uint8),
        "X": model.X_,
        "Y": model.Y_,
        "objective_history": model.objective_history_,
    }
    if model.sequence_ids_ is not None:
        arrays["sequence_ids"] = model.sequence_ids_
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def from_bytes(data: bytes, cls=None):
    """Read a model from :func:`to_bytes` output; raise ``UKRFormatError`` if malformed."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise UKRFormatError(f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(_ZIP_MAGIC):
        raise UKRFormatError(f"not a {FORMAT_NAME} model file: not an .npz (zip) archive")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            names = set(archive.files)
            if "header" not in names:
                raise UKRFormatError(f"not a {FORMAT_NAME} model file: no header")
            raw = archive["header"]
            arrays = {k: archive[k] for k in _ARRAYS if k in names}
    except UKRFormatError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as exc:
        raise UKRFormatError(f"corrupt or truncated {FORMAT_NAME} model file: {exc}") from None
    if raw.dtype != np.uint8 or raw.ndim != 1:
        raise UKRFormatError("the header must be a 1-D uint8 array of UTF-8 JSON")
    try:
        content = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UKRFormatError(f"the header is not valid UTF-8 JSON: {exc}") from None
    if not isinstance(content, dict):
        raise UKRFormatError("the header must be a JSON object")
    overlap = sorted(set(content) & set(_ARRAYS))
    if overlap:
        raise UKRFormatError(f"header must not contain the array entries {overlap}")
    for name in ("X", "Y", "objective_history"):
        if name not in arrays:
            raise UKRFormatError(f"missing array {name!r}")
    content.update(arrays)
    content.setdefault("sequence_ids", None)
    return _build(content, _default_cls(cls))


def save(model, path) -> None:
    """Write ``model`` to ``path`` (one ``.npz`` file) atomically: temp file, fsync, rename."""
    atomic_write_bytes(path, to_bytes(model))


def load(path, cls=None):
    """Read a model written by :func:`save`; raise ``UKRFormatError`` if malformed."""
    with open(os.fspath(path), "rb") as f:
        data = f.read()
    try:
        return from_bytes(data, cls)
    except UKRFormatError as exc:
        raise UKRFormatError(f"{os.fspath(path)}: {exc}") from None
