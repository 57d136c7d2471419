"""Input and hyper-parameter validation shared by the functional core and the estimator.

Types and ranges are declared with scikit-learn's constraint machinery
(:mod:`sklearn.utils._param_validation`: ``Interval``, ``StrOptions``, types, ``None``)
and checked by :func:`~sklearn.utils._param_validation.validate_parameter_constraints`
(the estimator does it through ``_parameter_constraints`` and ``_fit_context``).  A bad
value raises :class:`~sklearn.utils._param_validation.InvalidParameterError` (a
``ValueError`` and a ``TypeError``) with scikit-learn's message
``The 'name' parameter of caller must be ... Got ... instead.``

What scikit-learn has no constraint for is checked by the functions below, in the same
message form: the entries of a ``{dim: period}`` or ``{dim: width}`` dict, latent
dimension indices (which also depend on the latent dimension ``q``, known only at fit
time) and integer sequence labels.  :func:`check_array` converts the arrays of the
functional core (``objective``, the penalties) and names the offending argument; the
estimator's own inputs go through scikit-learn's ``validate_data`` / ``check_array``.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.utils._param_validation import (
    Interval,
    InvalidParameterError,
    StrOptions,
    validate_parameter_constraints,
)

__all__ = [
    "DIMS",
    "DTYPE",
    "INITS",
    "KERNEL",
    "LEAVE_OUT",
    "ORDER_KIND",
    "PERIODIC",
    "PERIODIC_WIDTH",
    "check_array",
    "check_dims",
    "check_periodic",
    "check_periodic_width",
    "check_sequence_ids",
    "validate_parameter_constraints",
]

KERNELS = ("gaussian", "quartic")
ORDER_KINDS = ("one_sided", "uniform")
DTYPES = ("float64", "float32")
INITS = ("pca", "random", "given")

# Constraint lists in scikit-learn's format, shared by the estimator and the functions.
KERNEL = [StrOptions(set(KERNELS))]
LEAVE_OUT = [Interval(Integral, 0, None, closed="left")]
PERIODIC = [dict, None]  # entries: check_periodic
PERIODIC_WIDTH = [Interval(Real, 0, None, closed="neither"), dict, None]  # check_periodic_width
ORDER_KIND = [StrOptions(set(ORDER_KINDS))]
DTYPE = [StrOptions(set(DTYPES))]
DIMS = ["array-like"]  # entries: check_dims

_PERIOD_MAP = "a dict {latent dimension (int >= 0): period (finite float > 0)}"
_WIDTH_MAP = "a dict {periodic dimension: width (finite float > 0) or None}"
_DIM_SEQUENCE = "a sequence of distinct latent dimensions (ints >= 0)"


def _is_int(value: Any) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_positive(value: Any) -> bool:
    return (
        isinstance(value, Real)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
        and value > 0
    )


def _invalid(name: str, caller: str, allowed: str, value: Any) -> InvalidParameterError:
    return InvalidParameterError(
        f"The {name!r} parameter of {caller} must be {allowed}. Got {value!r} instead."
    )


def _out_of_range(name: str, caller: str, bad: list[int], q: int) -> InvalidParameterError:
    return InvalidParameterError(
        f"The {name!r} parameter of {caller} refers to latent dimension(s) {bad}, "
        f"but the latent space has {q} dimension(s) (q = {q})."
    )


def check_array(
    value: Any, name: str, *, ndim: int, min_rows: int = 1, n_cols: int | None = None
) -> np.ndarray:
    """Return ``value`` as a finite float64 array of ``ndim`` dimensions or raise ``ValueError``."""
    if isinstance(value, str | bytes):
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array: {exc}") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(f"{name} must have at least {min_rows} row(s), got shape {arr.shape}")
    if ndim == 2 and arr.shape[1] < 1:
        raise ValueError(f"{name} must have at least one column, got shape {arr.shape}")
    if n_cols is not None and arr.shape[-1] != n_cols:
        raise ValueError(f"{name} must have {n_cols} column(s), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def check_sequence_ids(sequence_ids: Any, n_samples: int) -> np.ndarray | None:
    """Return the sequence ids as an int64 array of shape ``(n_samples,)``, or ``None``."""
    if sequence_ids is None:
        return None
    if isinstance(sequence_ids, str | bytes):
        raise ValueError("sequence_ids must be a 1-D array of integers")
    arr = np.asarray(sequence_ids)
    if arr.ndim != 1 or arr.shape[0] != n_samples:
        raise ValueError(
            f"sequence_ids must have shape ({n_samples},) (one id per sample), got {arr.shape}"
        )
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"sequence_ids must be integers, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating) and (
        not np.isfinite(arr).all() or not np.all(arr == np.round(arr))
    ):
        raise ValueError("sequence_ids must be integers (got non-integral or non-finite values)")
    return arr.astype(np.int64)


def check_dims(value: Any, name: str, q: int, caller: str = "UKR") -> tuple[int, ...]:
    """Validate a sequence of latent dimension indices against ``q``."""
    validate_parameter_constraints({name: DIMS}, {name: value}, caller_name=caller)
    items = list(np.asarray(value).ravel()) if isinstance(value, np.ndarray) else list(value)
    if not all(_is_int(v) and v >= 0 for v in items) or len(set(items)) != len(items):
        raise _invalid(name, caller, _DIM_SEQUENCE, value)
    dims = tuple(int(v) for v in items)
    bad = [d for d in dims if d >= q]
    if bad:
        raise _out_of_range(name, caller, bad, q)
    return dims


def check_periodic(periodic: Any, q: int, caller: str = "UKR") -> dict[int, float]:
    """Validate a ``{dim: period}`` dict (or ``None``) against ``q``."""
    validate_parameter_constraints({"periodic": PERIODIC}, {"periodic": periodic}, caller)
    if not periodic:
        return {}
    if not all(_is_int(k) and k >= 0 and _is_positive(v) for k, v in periodic.items()):
        raise _invalid("periodic", caller, _PERIOD_MAP, periodic)
    out = {int(k): float(v) for k, v in periodic.items()}
    bad = [d for d in out if d >= q]
    if bad:
        raise _out_of_range("periodic", caller, bad, q)
    return out


def check_periodic_width(
    width: Any, periodic: dict[int, float], caller: str = "UKR"
) -> dict[int, float | None]:
    """Resolve ``periodic_width`` (float, dict or None) to ``{dim: width or None}``."""
    validate_parameter_constraints(
        {"periodic_width": PERIODIC_WIDTH}, {"periodic_width": width}, caller
    )
    if width is None or not isinstance(width, dict):
        return {d: (None if width is None else float(width)) for d in periodic}
    if not all(_is_int(k) and (w is None or _is_positive(w)) for k, w in width.items()):
        raise _invalid("periodic_width", caller, _WIDTH_MAP, width)
    extra = sorted(set(width) - set(periodic))
    if extra:
        raise InvalidParameterError(
            f"The 'periodic_width' parameter of {caller} has entries for non-periodic "
            f"dimension(s) {extra} (periodic: {sorted(periodic)})."
        )
    return {d: (None if width.get(d) is None else float(width[d])) for d in periodic}
