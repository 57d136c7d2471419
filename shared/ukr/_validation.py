"""Input and hyper-parameter validation shared by the functional core and the estimator.

Every check raises :class:`ValueError` (or :class:`TypeError` for a wrong type)
whose message starts with the name of the offending parameter.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Integral, Real
from typing import Any

import numpy as np

KERNELS = ("gaussian", "quartic")
ORDER_KINDS = ("one_sided", "uniform")
DTYPES = ("float64", "float32")
INITS = ("pca", "random")


def _is_int(value: Any) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


class Interval:
    """A numeric range constraint, e.g. ``Interval(Integral, 0, None)`` for ``>= 0``."""

    def __init__(self, kind: type, low: float | None, high: float | None, *, closed: str = "both"):
        self.kind = kind
        self.low = low
        self.high = high
        self.closed = closed

    def is_satisfied_by(self, value: Any) -> bool:
        if self.kind is Integral:
            if not _is_int(value):
                return False
        elif not _is_real(value) or not math.isfinite(float(value)):
            return False
        left_closed = self.closed in ("both", "left")
        right_closed = self.closed in ("both", "right")
        if self.low is not None and (value < self.low or (not left_closed and value == self.low)):
            return False
        return not (
            self.high is not None
            and (value > self.high or (not right_closed and value == self.high))
        )

    def __str__(self) -> str:
        kind = "an int" if self.kind is Integral else "a finite float"
        lo = "-inf" if self.low is None else repr(self.low)
        hi = "inf" if self.high is None else repr(self.high)
        left = "[" if self.closed in ("both", "left") and self.low is not None else "("
        right = "]" if self.closed in ("both", "right") and self.high is not None else ")"
        return f"{kind} in the range {left}{lo}, {hi}{right}"


class StrOptions:
    """A string constraint: one of a fixed set of options."""

    def __init__(self, options: tuple[str, ...]):
        self.options = options

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, str) and value in self.options

    def __str__(self) -> str:
        return "a str among " + "{" + ", ".join(repr(o) for o in self.options) + "}"


class Options:
    """Any of a few plain constants (``None``) or types, described by ``text``."""

    def __init__(self, predicate: Any, text: str):
        self.predicate = predicate
        self.text = text

    def is_satisfied_by(self, value: Any) -> bool:
        return bool(self.predicate(value))

    def __str__(self) -> str:
        return self.text


NONE = Options(lambda v: v is None, "None")


def _is_dim_tuple(value: Any) -> bool:
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        return False
    try:
        items = list(value)
    except TypeError:
        return False
    return all(_is_int(v) and v >= 0 for v in items) and len(set(items)) == len(items)


def _is_period_map(value: Any) -> bool:
    return isinstance(value, Mapping) and all(
        _is_int(k) and k >= 0 and _is_real(v) and math.isfinite(float(v)) and v > 0
        for k, v in value.items()
    )


DIM_TUPLE = Options(_is_dim_tuple, "a sequence of distinct non-negative ints")
PERIOD_MAP = Options(_is_period_map, "a mapping {latent_dim (int >= 0): period (float > 0)}")
POSITIVE = Interval(Real, 0, None, closed="neither")
RANDOM_STATE = Options(
    lambda v: v is None or _is_int(v) or isinstance(v, np.random.Generator),
    "None, an int or a numpy.random.Generator",
)


def validate_parameter(name: str, value: Any, constraints: list[Any], owner: str = "UKR") -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` satisfies one of ``constraints``."""
    if any(c.is_satisfied_by(value) for c in constraints):
        return
    if len(constraints) == 1:
        allowed = str(constraints[0])
    else:
        allowed = ", ".join(str(c) for c in constraints[:-1]) + " or " + str(constraints[-1])
    raise ValueError(f"The {name!r} parameter of {owner} must be {allowed}. Got {value!r} instead.")


def check_kernel(kernel: Any) -> str:
    validate_parameter("kernel", kernel, [StrOptions(KERNELS)], owner="objective")
    return kernel


def check_leave_out(leave_out: Any) -> int:
    validate_parameter("leave_out", leave_out, [Interval(Integral, 0, None)], owner="objective")
    return int(leave_out)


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


def check_dims(value: Any, name: str, q: int) -> tuple[int, ...]:
    """Validate a sequence of latent dimension indices against ``q``."""
    validate_parameter(name, value, [DIM_TUPLE])
    dims = tuple(int(v) for v in value)
    bad = [d for d in dims if d >= q]
    if bad:
        raise ValueError(f"{name} refers to latent dimension(s) {bad}, but q = {q}")
    return dims


def check_periodic(periodic: Any, q: int) -> dict[int, float]:
    """Validate a ``{dim: period}`` mapping (or ``None``) against ``q``."""
    validate_parameter("periodic", periodic, [PERIOD_MAP, NONE])
    if not periodic:
        return {}
    out = {int(k): float(v) for k, v in periodic.items()}
    bad = [d for d in out if d >= q]
    if bad:
        raise ValueError(f"periodic refers to latent dimension(s) {bad}, but q = {q}")
    return out


def check_periodic_width(width: Any, periodic: dict[int, float]) -> dict[int, float | None]:
    """Resolve ``periodic_width`` (float, mapping or None) to ``{dim: width or None}``."""
    width_map = Options(
        lambda v: (
            isinstance(v, Mapping)
            and all(_is_int(k) and (x is None or POSITIVE.is_satisfied_by(x)) for k, x in v.items())
        ),
        "a mapping {periodic_dim: width > 0}",
    )
    validate_parameter("periodic_width", width, [POSITIVE, width_map, NONE])
    if width is None or _is_real(width):
        return {d: (None if width is None else float(width)) for d in periodic}
    extra = sorted(set(width) - set(periodic))
    if extra:
        raise ValueError(f"periodic_width has entries for non-periodic dimension(s) {extra}")
    return {d: (None if width.get(d) is None else float(width[d])) for d in periodic}
