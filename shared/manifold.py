"""A Manipulation Manifold: a fitted 2-D UKR plus the conventions that give it meaning.

Consumers (controller, store, demo) use this class and never need to know how
the manifold was built. The conventions:

* latent dim 0 is **time**: ``phase`` in ``[0, 1]`` maps linearly to it,
  ``latent = phase_origin + phase_span * phase``.

  - ``method="paper"``: a bounded interval, phase 0 = 0 % and phase 1 = 100 %
    of the movement (the latent extent of the training data). Stepping past
    100 % means jumping back to 0 %.
  - ``method="structured"``: a periodic dimension (period ``phase_span``), so
    ``phase`` is taken modulo 1 and 100 % is the same posture as 0 %.

* latent dim 1 is the **cap radius**: ``latent = radius_to_latent(radius_cm)``,
  a piecewise-linear map through the knots ``radius_knots_cm`` ->
  ``radius_knots_latent`` (linear extrapolation). For the paper method the
  map is the identity (the latent *is* the radius in cm, as in the paper); the
  structured method scales it so that neighbouring radii are about one
  kernel bandwidth apart.

``to_dict()`` is the document of :meth:`shared.ukr.UKR.to_dict` plus one entry,
``"manifold"``: the conventions (:meth:`conventions`, docs/ukr.md), stored once. The
trainer uploads this document, the store returns it unchanged
(``GET /manifolds/<name>/document``), and ``from_dict()`` rebuilds exactly what was
built, radius knots included. A plain UKR document gets default conventions (the latent
extent as 0..100 % and latent = cm).

Example:
    >>> m = Manifold.from_dict(doc)                      # doctest: +SKIP
    >>> q = m.evaluate(0.25, 2.0)                        # (24,) posture [rad]
    >>> phase, radius_cm, residual = m.project(q)
    >>> phases, postures = m.trajectory(2.0, steps=100)  # one movement cycle
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared.errors import InputError
from shared.keys import DEFAULT_TASK
from shared.ukr import UKR

TIME_DIM = 0
RADIUS_DIM = 1
DOCUMENT_KEY = "manifold"
CONVENTIONS_VERSION = 2
#: conventions version 1 travelled as ``manifold.<key>`` entries of the UKR params
_V1_PREFIX = "manifold."
_PHASE_GRID = 256


class ManifoldError(InputError):
    """A manifold document or argument that does not fit the conventions."""


def _as_float_array(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ManifoldError(f"{name} contains NaN or infinity")
    return arr


@dataclass
class Axis:
    """One task parameter's latent dimension: a piecewise-linear map through knots
    (value -> latent, linear extrapolation beyond the end knots)."""

    name: str
    dim: int
    knots: np.ndarray  # increasing parameter values (e.g. cm, m)
    latent_knots: np.ndarray  # the matching latent values (increasing)

    def __post_init__(self) -> None:
        v = _as_float_array(self.knots, f"{self.name} knots").ravel()
        lat = _as_float_array(self.latent_knots, f"{self.name} latent knots").ravel()
        if len(v) < 2 or len(v) != len(lat):
            raise ManifoldError(f"{self.name} knots need at least 2 matching (value, latent) pairs")
        if np.any(np.diff(v) <= 0) or np.any(np.diff(lat) <= 0):
            raise ManifoldError(
                f"{self.name} knots must be strictly increasing in value and latent"
            )
        self.knots, self.latent_knots, self.dim = v, lat, int(self.dim)

    @classmethod
    def linear(cls, name: str, dim: int, scale: float) -> Axis:
        """``latent = scale * value``."""
        return cls(name, dim, np.array([0.0, 1.0]), np.array([0.0, float(scale)]))

    @property
    def scale(self) -> float:
        """Latent units per parameter unit (the slope; constant if the map is linear)."""
        return float(
            (self.latent_knots[-1] - self.latent_knots[0]) / (self.knots[-1] - self.knots[0])
        )

    def to_latent(self, value: Any) -> np.ndarray:
        return _interp_linear(np.asarray(value, dtype=np.float64), self.knots, self.latent_knots)

    def from_latent(self, latent: Any) -> np.ndarray:
        return _interp_linear(np.asarray(latent, dtype=np.float64), self.latent_knots, self.knots)

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "dim": self.dim,
            "knots": [float(v) for v in self.knots],
            "latent_knots": [float(v) for v in self.latent_knots],
        }


@dataclass
class Manifold:
    """A fitted UKR with time (dim 0) and task-parameter (dims 1..k) conventions.

    Cap turning has one parameter, the radius (``radius_*`` names it); door opening
    three, the door position. Parameter values travel as a scalar or ``(...,)`` array
    when there is one parameter and as ``(..., k)`` arrays otherwise.

    Attributes:
        ukr: the fitted :class:`shared.ukr.UKR` (``1 + k``-D latent space).
        method: how it was built (``"paper"``, ``"structured"``, ...).
        phase_origin: latent time at phase 0.
        phase_span: latent length of phase 0 -> 1 (the period if periodic).
        axes: one :class:`Axis` per task parameter, dims 1..k in order.
        task: the manipulation task.
    """

    ukr: UKR
    method: str
    phase_origin: float
    phase_span: float
    axes: list[Axis]
    task: str = DEFAULT_TASK
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        X = getattr(self.ukr, "X_", None)
        if X is None:
            raise ManifoldError("the UKR must be fitted")
        self.axes = list(self.axes)
        if not self.axes or [a.dim for a in self.axes] != list(range(1, len(self.axes) + 1)):
            raise ManifoldError("parameter axes must be latent dims 1..k in order")
        if X.shape[1] != 1 + len(self.axes):
            raise ManifoldError(
                f"a manipulation manifold with {len(self.axes)} parameter(s) has "
                f"{1 + len(self.axes)} latent dims, got {X.shape[1]}"
            )
        self.phase_origin = float(self.phase_origin)
        self.phase_span = float(self.phase_span)
        if not (math.isfinite(self.phase_span) and self.phase_span > 0):
            raise ManifoldError(f"phase_span must be positive, got {self.phase_span}")
        if self.is_periodic and not math.isclose(self.period, self.phase_span, rel_tol=1e-9):
            raise ManifoldError(
                f"periodic time: phase_span {self.phase_span} must equal the period {self.period}"
            )

    @property
    def n_params(self) -> int:
        return len(self.axes)

    @property
    def param_names(self) -> list[str]:
        return [a.name for a in self.axes]

    @property
    def radius_axis(self) -> Axis:
        """The one parameter of a one-parameter (cap-turning) manifold."""
        if self.n_params != 1:
            raise ManifoldError(f"this manifold has {self.n_params} parameters, not one radius")
        return self.axes[0]

    @property
    def radius_knots_cm(self) -> np.ndarray:
        return self.radius_axis.knots

    @property
    def radius_knots_latent(self) -> np.ndarray:
        return self.radius_axis.latent_knots

    # --- conventions ------------------------------------------------------------------
    @property
    def periodic_dims(self) -> dict[int, float]:
        return {int(k): float(v) for k, v in (getattr(self.ukr, "periodic", None) or {}).items()}

    @property
    def is_periodic(self) -> bool:
        """True if the time dimension is periodic (no jump from 100 % back to 0 %)."""
        return TIME_DIM in self.periodic_dims

    @property
    def period(self) -> float | None:
        return self.periodic_dims.get(TIME_DIM)

    @property
    def n_samples(self) -> int:
        return int(self.ukr.X_.shape[0])

    @property
    def posture_dim(self) -> int:
        return int(self.ukr.Y_.shape[1])

    @property
    def radius_range(self) -> tuple[float, float]:
        """Radii [cm] covered by the training data (latent extent of dim 1)."""
        return self.param_range(0)

    def param_range(self, i: int) -> tuple[float, float]:
        """Values of parameter ``i`` covered by the training data (its latent extent)."""
        axis = self.axes[i]
        lat = self.ukr.X_[:, axis.dim]
        return float(axis.from_latent(np.min(lat))), float(axis.from_latent(np.max(lat)))

    @property
    def radius_scale(self) -> float:
        """Latent units per cm (slope of the radius map; constant if it is linear)."""
        return self.radius_axis.scale

    def radius_to_latent(self, radius_cm: Any) -> np.ndarray:
        return self.radius_axis.to_latent(radius_cm)

    def latent_to_radius(self, latent: Any) -> np.ndarray:
        return self.radius_axis.from_latent(latent)

    def params_to_latent(self, params: Any) -> np.ndarray:
        """Parameter values -> their latent coordinates, shape ``(..., k)``."""
        P = self._params(params)
        return np.stack([a.to_latent(P[..., i]) for i, a in enumerate(self.axes)], axis=-1)

    def latent_to_params(self, latent: Any) -> np.ndarray:
        """Latent parameter coordinates ``(..., k)`` -> values, shaped as :meth:`project` gives."""
        L = np.asarray(latent, dtype=np.float64)
        P = np.stack([a.from_latent(L[..., i]) for i, a in enumerate(self.axes)], axis=-1)
        return P[..., 0] if self.n_params == 1 else P

    def _params(self, params: Any) -> np.ndarray:
        P = _as_float_array(params, "parameters")
        if self.n_params == 1:
            return P[..., None]
        if P.shape[-1:] != (self.n_params,):
            raise ManifoldError(
                f"expected {self.n_params} parameter values ({', '.join(self.param_names)}), "
                f"got shape {P.shape}"
            )
        return P

    def phase_to_latent(self, phase: Any) -> np.ndarray:
        """Phase (0 = 0 %, 1 = 100 %) -> latent time. Wrapped (periodic) or clipped to [0, 1]."""
        phase = np.asarray(phase, dtype=np.float64)
        phase = np.mod(phase, 1.0) if self.is_periodic else np.clip(phase, 0.0, 1.0)
        return self.phase_origin + self.phase_span * phase

    def latent_to_phase(self, latent: Any) -> np.ndarray:
        phase = (np.asarray(latent, dtype=np.float64) - self.phase_origin) / self.phase_span
        return np.mod(phase, 1.0) if self.is_periodic else np.clip(phase, 0.0, 1.0)

    def to_latent(self, phase: Any, params: Any) -> np.ndarray:
        """(..., 1 + k) latent points for broadcast ``phase`` and parameter values."""
        lat = self.params_to_latent(params)
        t = self.phase_to_latent(np.asarray(phase, float))
        shape = np.broadcast_shapes(t.shape, lat.shape[:-1])
        t = np.broadcast_to(t, shape)
        lat = np.broadcast_to(lat, (*shape, self.n_params))
        return np.concatenate([t[..., None], lat], axis=-1)

    # --- computing -----------------------------------------------------------------------
    def evaluate(self, phase: Any, params: Any) -> np.ndarray:
        """Posture(s) [rad] at ``phase`` in [0, 1] and the parameters: shape (..., D)."""
        Z = self.to_latent(phase, params)
        Z = _as_float_array(Z, "phase/parameters")
        flat = Z.reshape(-1, Z.shape[-1])
        out = np.asarray(self.ukr.inverse_transform(flat))
        return out.reshape(*Z.shape[:-1], out.shape[-1])

    def project(self, postures: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Posture(s) (..., D) -> (phase, parameters, residual [rad, Euclidean norm])."""
        Y = _as_float_array(postures, "postures")
        flat = Y.reshape(-1, Y.shape[-1])
        X, residuals = self.ukr.transform(flat, return_residuals=True)
        shape = Y.shape[:-1]
        phase = self.latent_to_phase(X[:, TIME_DIM]).reshape(shape)
        params = self.latent_to_params(X[:, 1:])
        params = params.reshape(shape if self.n_params == 1 else (*shape, self.n_params))
        return phase, params, np.asarray(residuals, dtype=np.float64).reshape(shape)

    def project_phase(self, postures: Any, params: Any) -> tuple[np.ndarray, np.ndarray]:
        """Best phase of each posture (n, D) at fixed parameters -> (phase (n,), residual (n,)).

        A dense grid over the phase followed by a parabolic refinement (used for the
        phase alignment of held-out demonstrations, and by a controller that knows the radius).
        """
        Y = _as_float_array(postures, "postures")
        single = Y.ndim == 1
        Y = np.atleast_2d(Y)
        g = _PHASE_GRID
        grid = np.arange(g) / g if self.is_periodic else np.linspace(0.0, 1.0, g)
        F = self.evaluate(grid, params)  # (g, D)
        d2 = (
            np.sum(Y * Y, axis=1)[:, None] - 2.0 * Y @ F.T + np.sum(F * F, axis=1)[None, :]
        )  # (n, g)
        best = np.argmin(d2, axis=1)
        step = grid[1] - grid[0]
        rows = np.arange(len(Y))
        if self.is_periodic:
            lo, hi = (best - 1) % g, (best + 1) % g
        else:
            lo, hi = np.clip(best - 1, 0, g - 1), np.clip(best + 1, 0, g - 1)
        f0, fl, fh = d2[rows, best], d2[rows, lo], d2[rows, hi]
        denom = fl - 2.0 * f0 + fh
        inner = (lo != best) & (hi != best) & (denom > 0)
        offset = np.where(inner, 0.5 * (fl - fh) / np.where(denom > 0, denom, 1.0), 0.0)
        phase = grid[best] + np.clip(offset, -1.0, 1.0) * step
        phase = np.mod(phase, 1.0) if self.is_periodic else np.clip(phase, 0.0, 1.0)
        residual = np.linalg.norm(Y - self.evaluate(phase, params), axis=1)
        # Keep the grid point where the refinement did not help (non-quadratic neighbourhood).
        worse = residual**2 > f0 + 1e-15
        if np.any(worse):
            phase[worse] = grid[best[worse]]
            residual[worse] = np.sqrt(np.maximum(f0[worse], 0.0))
        return (phase[0], residual[0]) if single else (phase, residual)

    def trajectory(self, params: Any, steps: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """One movement cycle at the parameters: (phase (steps,), postures (steps, D)).

        Paper manifold: phases 0 .. 1 inclusive (the next step jumps back to 0).
        Periodic manifold: phases k / steps, k = 0 .. steps - 1 (the next step is phase 0).
        """
        steps = int(steps)
        if steps < 2:
            raise ManifoldError(f"steps must be at least 2, got {steps}")
        phase = np.arange(steps) / steps if self.is_periodic else np.linspace(0.0, 1.0, steps)
        return phase, self.evaluate(phase, params)

    # --- serialisation ---------------------------------------------------------------------
    def conventions(self) -> dict[str, Any]:
        """The conventions as a JSON-able dict (the ``"manifold"`` entry of :meth:`to_dict`)."""
        return {
            "version": CONVENTIONS_VERSION,
            "method": self.method,
            "task": self.task,
            "time": {
                "dim": TIME_DIM,
                "periodic": self.is_periodic,
                "origin": self.phase_origin,
                "span": self.phase_span,
            },
            "parameters": [a.describe() for a in self.axes],
            "extra": dict(self.extra),
        }

    def to_dict(self) -> dict[str, Any]:
        """``UKR.to_dict()`` plus the conventions under ``"manifold"``."""
        return {**self.ukr.to_dict(), DOCUMENT_KEY: self.conventions()}

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> Manifold:
        """Read :meth:`to_dict` output; a plain UKR document gets the default conventions."""
        if not isinstance(doc, dict) or not isinstance(doc.get("params"), dict):
            raise ManifoldError("a manifold document is a dict with 'params'")
        params = dict(doc["params"])
        legacy = {
            k[len(_V1_PREFIX) :]: params.pop(k) for k in list(params) if k.startswith(_V1_PREFIX)
        }
        ukr = UKR.from_dict(
            {k: v for k, v in doc.items() if k != DOCUMENT_KEY} | {"params": params}
        )
        conv = doc.get(DOCUMENT_KEY)
        if conv is None and legacy:
            conv = _from_v1(legacy)
        if conv is None:
            return cls.from_ukr(ukr, method="structured" if _time_periodic(ukr) else "paper")
        if not isinstance(conv, dict):
            raise ManifoldError(f"'{DOCUMENT_KEY}' must be an object, got {type(conv).__name__}")
        if int(conv.get("version", 0)) > CONVENTIONS_VERSION:
            raise ManifoldError(f"manifold conventions version {conv['version']} is too new")
        try:
            time_axis = conv["time"]
            if int(time_axis["dim"]) != TIME_DIM:
                raise ManifoldError("time must be latent dim 0")
            axes = [
                Axis(str(p["name"]), int(p["dim"]), p["knots"], p["latent_knots"])
                for p in conv["parameters"]
            ]
            return cls(
                ukr=ukr,
                method=str(conv["method"]),
                phase_origin=float(time_axis["origin"]),
                phase_span=float(time_axis["span"]),
                axes=axes,
                task=str(conv.get("task", DEFAULT_TASK)),
                extra=dict(conv.get("extra") or {}),
            )
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, ManifoldError):
                raise
            raise ManifoldError(f"malformed '{DOCUMENT_KEY}' entry: {exc!r}") from None

    @classmethod
    def from_ukr(
        cls,
        ukr: UKR,
        *,
        method: str,
        radius_scale: float = 1.0,
        phase_origin: float | None = None,
        task: str = DEFAULT_TASK,
        param_scales: dict[str, float] | None = None,
    ) -> Manifold:
        """Wrap a fitted UKR with linear conventions.

        Time: periodic -> period as span (origin ``phase_origin`` or 0); bounded -> the
        latent extent of the training data. Parameters: ``latent = scale * value``, one
        axis per entry of ``param_scales`` (name -> scale, in latent dim order), or the
        radius (``latent = radius_scale * cm``).
        """
        X = ukr.X_
        period = _time_periodic(ukr)
        if period is not None:
            origin = 0.0 if phase_origin is None else float(phase_origin)
            span = float(period)
        else:
            lo, hi = float(np.min(X[:, TIME_DIM])), float(np.max(X[:, TIME_DIM]))
            origin = lo if phase_origin is None else float(phase_origin)
            span = hi - origin
        scales = param_scales or {"radius_cm": float(radius_scale)}
        axes = [Axis.linear(name, i + 1, sc) for i, (name, sc) in enumerate(scales.items())]
        return cls(
            ukr=ukr, method=method, phase_origin=origin, phase_span=span, axes=axes, task=task
        )


def _from_v1(conv: dict[str, Any]) -> dict[str, Any]:
    """Conventions version 1 (flat ``manifold.*`` params) in the version 2 layout."""
    known = {
        "version", "method", "task", "time_dim", "radius_dim", "periodic", "phase_origin",
        "phase_span", "radius_scale", "radius_knots_cm", "radius_knots_latent", "latent_units",
    }  # fmt: skip
    return {
        "version": 1,
        "method": conv.get("method", "paper"),
        "task": conv.get("task", DEFAULT_TASK),
        "time": {
            "dim": conv.get("time_dim", TIME_DIM),
            "origin": conv.get("phase_origin"),
            "span": conv.get("phase_span"),
        },
        "parameters": [
            {
                "name": "radius_cm",
                "dim": conv.get("radius_dim", RADIUS_DIM),
                "knots": conv.get("radius_knots_cm"),
                "latent_knots": conv.get("radius_knots_latent"),
            }
        ],
        "extra": {k: v for k, v in conv.items() if k not in known},
    }


def _time_periodic(ukr: UKR) -> float | None:
    periodic = getattr(ukr, "periodic", None) or {}
    return {int(k): float(v) for k, v in periodic.items()}.get(TIME_DIM)


def _interp_linear(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp with linear extrapolation beyond the end knots."""
    y = np.interp(x, xp, fp)
    lo_slope = (fp[1] - fp[0]) / (xp[1] - xp[0])
    hi_slope = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    y = np.where(x < xp[0], fp[0] + (x - xp[0]) * lo_slope, y)
    y = np.where(x > xp[-1], fp[-1] + (x - xp[-1]) * hi_slope, y)
    return y if y.ndim else y[()]


__all__ = ["Axis", "Manifold", "ManifoldError"]
