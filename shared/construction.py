"""Constructing the Manipulation Manifold: the paper's way and the structured way.

No Zenoh here: functions take a :class:`shared.dataset.Dataset` (or its sequences)
and return a :class:`shared.manifold.Manifold`.

``method="paper"`` (Steffen, Haschke, Ritter, IROS 2008, Section IV and Fig. 2):

1. radii in increasing order; the first sequence of the smallest radius gets
   1-D latent parameters equidistant in a fixed interval, in sample order, and
   a 1-D UKR is trained on it (Fig. 2a);
2. every further sequence of that radius is projected pointwise into the
   current manifold's latent space (temporal synchronisation), combined with
   it, and the combination is retrained (Fig. 2b);
3. the first sequence of the next radius is projected into the previous
   radius' final manifold and these projections initialise the new radius'
   first manifold (Fig. 2c); then step 2 for the rest of that radius;
4. the per-radius 1-D manifolds are stacked into one 2-D manifold by adding
   the radius [cm] as second latent coordinate, without further training.

Every (re)training minimises the paper's UKR error while each latent stays between
its sequence neighbours and inside the fixed interval (``shared/ordered.py``;
``PaperConfig(keep_order=False)`` is unconstrained training, which shuffles the
near-still contact postures of recorded cycles).

``method="structured"`` (what the paper's conclusion asks for, after the
structured-UKR follow-up work): one 2-D UKR learned from all sequences at once,
with a periodic time dimension (period 1: no jump from 100 % back to 0 %), the
chronological-order hint on time, the parameter-constancy hint on the radius
dimension, and the radius dimension tied to each sequence's known radius,
scaled so that neighbouring radii are 1.5 kernel bandwidths apart.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from shared.dataset import Dataset, Demonstration
from shared.errors import InputError
from shared.keys import DEFAULT_TASK
from shared.manifold import RADIUS_DIM, TIME_DIM, Axis, Manifold
from shared.messages.trainer import METHODS
from shared.ordered import fit_order_preserving
from shared.ukr import UKR

#: the paper recorded 5 per radius; with 1 there is no temporal synchronisation step
MIN_SEQUENCES_PER_RADIUS = 2

Progress = Callable[[str, float, str], None]


def _no_progress(stage: str, fraction: float, message: str) -> None:
    pass


class ConstructionError(InputError):
    """Input that cannot be turned into a manifold; raised before any training starts."""


@dataclass(frozen=True)
class PaperConfig:
    """Hyper-parameters of the paper's construction.

    Args:
        init_interval: latent interval of the equidistant initialisation of the very first
            sequence (the bandwidth is 1, so its length sets the initial smoothing).
        kernel, leave_out: UKR kernel and leave-K-out CV.
        max_iter: L-BFGS iterations per (re)training of a 1-D manifold.
        tol: convergence tolerance of each training.
        radius_scale: latent units per cm of the stacked radius dimension (1 = the paper:
            the latent value *is* the radius in cm).
        projection_window: the pointwise projection of a new sequence searches each
            posture's latent time within this fraction of the latent extent around its
            sample-order position (its relative index in the sequence); ``None`` searches
            the whole extent (the global optimum, which on a nearly closed cycle sends the
            last postures of a sequence to the start of the manifold).
    """

    init_interval: tuple[float, float] = (0.0, 10.0)
    kernel: str = "gaussian"
    leave_out: int = 1
    max_iter: int = 100
    tol: float = 1e-6
    radius_scale: float = 1.0
    projection_window: float | None = 0.3
    keep_order: bool = True
    latent_margin: float | None = 0.1
    random_state: int = 0


@dataclass(frozen=True)
class StructuredConfig:
    """Hyper-parameters of the structured construction.

    Args:
        period: period of the time dimension (phase = latent / period mod 1).
        periodic_width: kernel width of the time dimension as a fraction of the period.
        radius_scale: latent units per cm; ``None`` = 1.5 / (smallest gap between radii),
            i.e. neighbouring radii 1.5 bandwidths apart.
        lambda_order: weight of the chronological-order hint (time must advance along
            each sequence).
        order_kind: ``"one_sided"`` (penalise backward steps) or ``"uniform"``.
        lambda_constancy: weight of the parameter-constancy hint on the radius dim.
        tie_radius: keep the radius dim fixed at each sequence's known (scaled) radius;
            with ``False`` it is optimised from there under the constancy hint and the
            radius map is recalibrated through the per-radius mean latents.
        max_iter, tol, kernel, leave_out: as for the UKR.
    """

    period: float = 1.0
    periodic_width: float = 0.04
    radius_scale: float | None = None
    lambda_order: float = 0.1
    order_kind: str = "uniform"
    lambda_constancy: float = 1.0
    tie_radius: bool = True
    kernel: str = "gaussian"
    leave_out: int = 1
    max_iter: int = 300
    tol: float = 1e-7
    random_state: int = 0


@dataclass
class Construction:
    """The result of one construction run."""

    manifold: Manifold
    method: str
    train_time_s: float
    n_sequences: int
    n_samples: int
    radii_cm: list[float]
    config: dict[str, Any]
    #: latent time of every training sample along its sequence, per sequence id
    sequence_latents: dict[int, np.ndarray] = field(default_factory=dict)
    fits: int = 0


# --- validation --------------------------------------------------------------------------
def validate(
    sequences: Sequence[Demonstration],
    method: str,
    *,
    min_per_radius: int = 1,
    min_postures: int = 4,
) -> dict[float, list[Demonstration]]:
    """Check the input of a 2-D construction; return the sequences grouped by radius.

    Raises :class:`ConstructionError` (naming the field) for: an unknown method, no
    sequences, sequences of different posture dimension, NaN/inf postures, sequences that
    are too short, too few sequences for a radius, or a single radius.
    """
    if method not in METHODS:
        raise ConstructionError(f"unknown method {method!r}; one of {', '.join(METHODS)}", "method")
    if not sequences:
        raise ConstructionError("no sequences to train on", "dataset")
    dims = {}
    for s in sequences:
        p = np.asarray(s.postures)
        if p.ndim != 2:
            raise ConstructionError(
                f"sequence {s.sequence_id}: postures must be 2-D (n, D), got shape {p.shape}",
                "postures",
            )
        dims.setdefault(p.shape[1], []).append(s.sequence_id)
        if not np.all(np.isfinite(p)):
            raise ConstructionError(
                f"sequence {s.sequence_id}: postures contain NaN or inf", "postures"
            )
        if len(p) < min_postures:
            raise ConstructionError(
                f"sequence {s.sequence_id}: {len(p)} postures, at least {min_postures} needed",
                "postures",
            )
        if not (math.isfinite(float(s.radius_cm)) and s.radius_cm > 0):
            raise ConstructionError(
                f"sequence {s.sequence_id}: radius_cm must be positive", "radius_cm"
            )
    if len(dims) > 1:
        detail = "; ".join(f"D={d}: sequences {ids[:5]}" for d, ids in sorted(dims.items()))
        raise ConstructionError(
            f"sequences have different posture dimensions ({detail})", "postures"
        )
    ids = [s.sequence_id for s in sequences]
    if len(set(ids)) != len(ids):
        raise ConstructionError("sequence ids must be unique", "sequence_id")
    groups: dict[float, list[Demonstration]] = {}
    for s in sequences:
        groups.setdefault(float(s.radius_cm), []).append(s)
    groups = dict(sorted(groups.items()))
    if len(groups) < 2:
        only = next(iter(groups))
        raise ConstructionError(
            f"the 2-D {method} method needs at least 2 different radii, got only {only} cm",
            "radius_cm",
        )
    few = {r: len(g) for r, g in groups.items() if len(g) < min_per_radius}
    if few:
        detail = ", ".join(f"{r} cm: {n}" for r, n in few.items())
        raise ConstructionError(
            f"too few sequences for radius ({detail}); at least {min_per_radius} per radius",
            "radius_cm",
        )
    return groups


# --- helpers -----------------------------------------------------------------------------
def _latents_by_sequence(X: np.ndarray, ids: np.ndarray) -> dict[int, np.ndarray]:
    return {int(s): X[ids == s, TIME_DIM].copy() for s in np.unique(ids)}


def _fit(model: UKR, Y: np.ndarray, X0: np.ndarray, ids: np.ndarray) -> UKR:
    """Train ``model`` (constructed with ``init="given"``) from the latents ``X0``."""
    return model.fit(Y, X0=X0, sequence_ids=ids)


def fitted_without_training(
    X: np.ndarray, Y: np.ndarray, ids: np.ndarray, *, kernel: str, leave_out: int
) -> UKR:
    """A fitted UKR whose latent parameters are exactly ``X`` (``max_iter=0``: no training)."""
    model = UKR(kernel=kernel, leave_out=leave_out, init="given", max_iter=0)
    return model.fit(Y, X0=X, sequence_ids=ids)


def project_sequence(
    model: UKR, Y: np.ndarray, window: float | None, grid: int = 512
) -> np.ndarray:
    """Pointwise projection of a sequence's postures (n, D) into a 1-D manifold -> (n, 1).

    Every posture is projected on its own: the latent time minimising ``||y - f(x)||`` on
    a dense grid over the latent extent (parabolic refinement between grid points). With
    ``window``, posture ``i`` of ``n`` only searches within ``window * extent`` of
    ``lo + extent * i / (n - 1)``, its position by sample order.
    """
    lo, hi = float(model.latent_min_[0]), float(model.latent_max_[0])
    extent = max(hi - lo, 1e-12)
    xs = np.linspace(lo, hi, grid)
    F = model.inverse_transform(xs[:, None])
    d2 = np.sum(Y * Y, axis=1)[:, None] - 2.0 * Y @ F.T + np.sum(F * F, axis=1)[None, :]
    if window is not None:
        guess = lo + extent * np.linspace(0.0, 1.0, len(Y))
        d2 = np.where(np.abs(xs[None, :] - guess[:, None]) <= window * extent, d2, np.inf)
    best = np.argmin(d2, axis=1)
    rows = np.arange(len(Y))
    lo_i, hi_i = np.maximum(best - 1, 0), np.minimum(best + 1, grid - 1)
    f0, fl, fh = d2[rows, best], d2[rows, lo_i], d2[rows, hi_i]
    denom = fl - 2.0 * f0 + fh
    ok = (lo_i != best) & (hi_i != best) & np.isfinite(denom) & (denom > 0)
    offset = np.where(ok, 0.5 * (fl - fh) / np.where(ok, denom, 1.0), 0.0)
    x = xs[best] + np.clip(offset, -1.0, 1.0) * (xs[1] - xs[0])
    return np.clip(x, lo, hi)[:, None]


# --- the paper's construction -------------------------------------------------------------
def build_paper(
    groups: dict[float, list[Demonstration]],
    config: PaperConfig | None = None,
    progress: Progress = _no_progress,
    *,
    task: str = DEFAULT_TASK,
) -> Construction:
    cfg = config or PaperConfig()
    t0 = time.perf_counter()
    total = sum(len(g) for g in groups.values())
    done = 0
    fits = 0

    def new_ukr() -> UKR:
        return UKR(
            kernel=cfg.kernel,
            leave_out=cfg.leave_out,
            init="given",
            max_iter=cfg.max_iter,
            tol=cfg.tol,
            random_state=cfg.random_state,
        )

    bounds = None
    if cfg.latent_margin is not None:
        a, b = cfg.init_interval
        bounds = (a - cfg.latent_margin * (b - a), b + cfg.latent_margin * (b - a))
    per_radius: dict[float, UKR] = {}
    previous: UKR | None = None
    for radius, seqs in groups.items():
        current: UKR | None = None
        for j, seq in enumerate(seqs):
            Ys = seq.postures
            ids_s = np.full(len(Ys), seq.sequence_id, dtype=np.int64)
            if current is None and previous is None:
                # Fig. 2a: equidistant in a fixed interval, in sample order.
                a, b = cfg.init_interval
                X0 = np.linspace(a, b, len(Ys))[:, None]
                Y, ids = Ys, ids_s
            elif current is None:
                # Fig. 2c: project into the previous radius' manifold to initialise.
                assert previous is not None
                X0 = project_sequence(previous, Ys, cfg.projection_window)
                Y, ids = Ys, ids_s
            else:
                # Fig. 2b: project into the current manifold, combine, retrain.
                Xs = project_sequence(current, Ys, cfg.projection_window)
                X0 = np.vstack([current.X_, Xs])
                Y = np.vstack([current.Y_, Ys])
                ids = np.concatenate([current.sequence_ids_, ids_s])
            X0 = np.asarray(X0, dtype=np.float64)
            if cfg.keep_order:
                current = fit_order_preserving(
                    Y, X0, ids, bounds=bounds, kernel=cfg.kernel, leave_out=cfg.leave_out,
                    max_iter=cfg.max_iter, tol=cfg.tol,
                )  # fmt: skip
            else:
                current = _fit(new_ukr(), Y, X0, ids)
            fits += 1
            done += 1
            progress(
                "construct",
                done / total,
                f"radius {radius} cm: sequence {j + 1}/{len(seqs)} trained (N={len(Y)})",
            )
        assert current is not None
        per_radius[radius] = current
        previous = current

    # Stack: add the radius [cm] as second latent coordinate, no further training.
    X = np.vstack(
        [
            np.column_stack([m.X_[:, 0], np.full(len(m.X_), cfg.radius_scale * r)])
            for r, m in per_radius.items()
        ]
    )
    Y = np.vstack([m.Y_ for m in per_radius.values()])
    ids = np.concatenate([m.sequence_ids_ for m in per_radius.values()])
    stacked = fitted_without_training(X, Y, ids, kernel=cfg.kernel, leave_out=cfg.leave_out)
    manifold = Manifold.from_ukr(stacked, method="paper", radius_scale=cfg.radius_scale, task=task)
    elapsed = time.perf_counter() - t0
    return Construction(
        manifold=manifold,
        method="paper",
        train_time_s=elapsed,
        n_sequences=total,
        n_samples=len(Y),
        radii_cm=list(groups),
        config=asdict(cfg),
        sequence_latents=_latents_by_sequence(X, ids),
        fits=fits,
    )


# --- the structured construction ---------------------------------------------------------
#: latent distance between the closest two radii, in kernel bandwidths
RADIUS_SPACING = 1.5


def default_radius_scale(radii: Sequence[float]) -> float:
    """Latent units per cm so that the closest two radii are 1.5 bandwidths apart.

    At 1 bandwidth the kernel averages so much across radii that the postures at the
    smallest and largest radius are those of caps ~0.25 cm further inside the range
    (the radius a grasp projects to is pulled inwards); at 1.5 the leave-one-out and
    leave-one-radius-out errors are also lower (docs/trainer.md).
    """
    r = np.unique(np.asarray(radii, dtype=np.float64))
    return float(RADIUS_SPACING / np.min(np.diff(r)))


def build_structured(
    groups: dict[float, list[Demonstration]],
    config: StructuredConfig | None = None,
    progress: Progress = _no_progress,
    *,
    task: str = DEFAULT_TASK,
) -> Construction:
    cfg = config or StructuredConfig()
    if cfg.radius_scale is None:
        cfg = replace(cfg, radius_scale=default_radius_scale(list(groups)))
    scale = float(cfg.radius_scale)
    t0 = time.perf_counter()
    seqs = [s for g in groups.values() for s in g]
    Y = np.vstack([s.postures for s in seqs])
    ids = np.concatenate([np.full(len(s), s.sequence_id, dtype=np.int64) for s in seqs])
    # Initialisation: each sequence spans one period in sample order (no synchronisation
    # by hand), radius at its known value.
    X0 = np.vstack(
        [
            np.column_stack(
                [cfg.period * np.arange(len(s)) / len(s), np.full(len(s), scale * s.radius_cm)]
            )
            for s in seqs
        ]
    )
    progress("construct", 0.0, f"structured UKR on N={len(Y)} samples, {len(seqs)} sequences")
    model = UKR(
        kernel=cfg.kernel,
        leave_out=cfg.leave_out,
        periodic={TIME_DIM: cfg.period},
        periodic_width=cfg.periodic_width,
        lambda_order=cfg.lambda_order,
        order_dims=(TIME_DIM,),
        order_kind=cfg.order_kind,
        lambda_constancy=cfg.lambda_constancy,
        constancy_dims=(RADIUS_DIM,),
        fixed_dims=(RADIUS_DIM,) if cfg.tie_radius else (),
        init="given",
        max_iter=cfg.max_iter,
        tol=cfg.tol,
        random_state=cfg.random_state,
    )
    model = _fit(model, Y, X0, ids)
    progress("construct", 1.0, "structured UKR trained")
    X = model.X_
    # Phase 0 = where the demonstrations start (circular mean of the first samples).
    starts = np.array([X[ids == s.sequence_id][0, TIME_DIM] for s in seqs])
    angle = np.angle(np.mean(np.exp(2j * np.pi * starts / cfg.period)))
    origin = float(np.mod(angle / (2 * np.pi) * cfg.period, cfg.period))
    manifold = Manifold.from_ukr(
        model, method="structured", radius_scale=scale, phase_origin=origin, task=task
    )
    if not cfg.tie_radius:
        radii = np.array(list(groups))
        lat = np.array(
            [
                np.mean(X[np.isin(ids, [s.sequence_id for s in g]), RADIUS_DIM])
                for g in groups.values()
            ]
        )
        if np.all(np.diff(lat) > 0):
            manifold.axes[0] = Axis(manifold.axes[0].name, RADIUS_DIM, radii, lat)
    elapsed = time.perf_counter() - t0
    return Construction(
        manifold=manifold,
        method="structured",
        train_time_s=elapsed,
        n_sequences=len(seqs),
        n_samples=len(Y),
        radii_cm=list(groups),
        config=asdict(cfg),
        sequence_latents=_latents_by_sequence(X, ids),
        fits=1,
    )


def build(
    dataset: Dataset | Sequence[Demonstration],
    method: str,
    config: PaperConfig | StructuredConfig | None = None,
    progress: Progress = _no_progress,
    *,
    task: str = DEFAULT_TASK,
    max_iter: int | None = None,
    min_per_radius: int = MIN_SEQUENCES_PER_RADIUS,
) -> Construction:
    """Validate, then construct with ``method`` ("paper" or "structured")."""
    sequences = dataset.sequences if isinstance(dataset, Dataset) else list(dataset)
    groups = validate(sequences, method, min_per_radius=min_per_radius)
    if method == "paper":
        cfg = config if isinstance(config, PaperConfig) else PaperConfig()
        if max_iter is not None:
            cfg = replace(cfg, max_iter=max_iter)
        return build_paper(groups, cfg, progress, task=task)
    cfg = config if isinstance(config, StructuredConfig) else StructuredConfig()
    if max_iter is not None:
        cfg = replace(cfg, max_iter=max_iter)
    return build_structured(groups, cfg, progress, task=task)
