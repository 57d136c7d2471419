"""Evaluation of a Manipulation Manifold, the same for both construction methods.

Every number is stored with the manifold (flat ``metrics``, floats only):

* ``loo_rms_deg``: leave-one-out reconstruction error of the final manifold, RMS
  over samples and joints [deg] (each training posture reconstructed without itself,
  Eq. (4) of the paper with K = 1, at its own latent position);
* ``loro_rms_deg_r<r>``: leave-one-radius-out generalisation for every inner radius
  ``r``: the method is re-run without the sequences of radius ``r``; each held-out
  posture is phase-aligned by projection onto the manifold at latent radius ``r``
  (best phase at that radius) and the RMS error there is reported [deg];
  ``loro_rms_deg`` is their mean;
* ``border_jump_deg``: the largest joint difference between the 100 % and the 0 %
  posture, i.e. across the reset of a 100-step cycle, max over the training radii
  [deg]. For the periodic (structured) manifold, 100 % is 0 %, so the last step of
  the cycle (99 % -> 0 %) is measured; ``step_median_deg`` is the median of the
  other steps, for scale;
* ``monotonic_sequences`` / ``monotonic_fraction``: training sequences whose latent
  time strictly increases from sample to sample (periodic steps unwrapped into
  ``[-T/2, T/2)``); ``monotonic_step_fraction`` over all steps; ``phase_advance_mean``
  the mean time covered by a sequence in phase units;
* ``train_time_s`` (the construction alone), ``loro_time_s``, ``eval_time_s``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from shared.construction import (
    Construction,
    PaperConfig,
    StructuredConfig,
    build,
)
from shared.dataset import Dataset, DatasetError, Demonstration, as_demonstrations
from shared.manifold import TIME_DIM, Manifold
from shared.ukr import objective

Progress = Callable[[str, float, str], None]
CYCLE_STEPS = 100


def _no_progress(stage: str, fraction: float, message: str) -> None:
    pass


def rms_deg(err: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.square(err)))))


@dataclass
class Evaluation:
    method: str
    metrics: dict[str, float]
    loro: dict[float, float] = field(default_factory=dict)
    per_sequence_monotonic: dict[int, bool] = field(default_factory=dict)


def loo_rms_deg(manifold: Manifold) -> float:
    """Leave-one-out reconstruction error [deg RMS per joint] of the final latent positions."""
    u = manifold.ukr
    value, _ = objective(
        u.X_,
        u.Y_,
        kernel=u.kernel,
        leave_out=1,
        sequence_ids=u.sequence_ids_,
        periodic=u.periodic,
        periodic_width=getattr(u, "periodic_width_", None) or 0.1,
    )
    return float(np.degrees(np.sqrt(value / u.Y_.shape[1])))


def border_jump(manifold: Manifold, radii: list[float]) -> tuple[float, float]:
    """(max joint jump across the cycle reset [deg], median step [deg]) over ``radii``."""
    jumps, steps = [], []
    for r in radii:
        _, traj = manifold.trajectory(r, CYCLE_STEPS)
        jumps.append(np.max(np.abs(traj[-1] - traj[0])))
        steps.append(np.max(np.abs(np.diff(traj, axis=0)), axis=1))
    return float(np.degrees(max(jumps))), float(np.degrees(np.median(np.concatenate(steps))))


def monotonicity(manifold: Manifold) -> tuple[dict[int, bool], float, float]:
    """Per sequence: does latent time strictly increase? Plus step fraction, mean advance."""
    u = manifold.ukr
    ids = u.sequence_ids_ if u.sequence_ids_ is not None else np.zeros(len(u.X_), dtype=int)
    period = manifold.period
    ok: dict[int, bool] = {}
    positive = total = 0
    advances = []
    for s in np.unique(ids):
        t = u.X_[ids == s, TIME_DIM]
        d = np.diff(t)
        if period is not None:
            d = np.mod(d + period / 2, period) - period / 2
        ok[int(s)] = bool(np.all(d > 0))
        positive += int(np.sum(d > 0))
        total += len(d)
        advances.append(float(np.sum(d)) / manifold.phase_span)
    return ok, positive / max(total, 1), float(np.mean(advances))


class PhaseModel(Protocol):
    """What the leave-one-radius-out metric needs of a model (a Manifold or a ContextualProMP)."""

    def evaluate(self, phase: Any, radius_cm: Any) -> np.ndarray: ...

    def project_phase(self, postures: Any, radius_cm: float) -> tuple[np.ndarray, np.ndarray]: ...


def held_out_rms_deg(model: PhaseModel, held: list[Demonstration], radius_cm: float) -> float:
    """One fold's number: each held-out posture phase-aligned by projection onto the
    model's movement at ``radius_cm``, then the RMS over postures and joints [deg]."""
    errs = []
    for s in held:
        phase, _ = model.project_phase(s.postures, radius_cm)
        errs.append(s.postures - model.evaluate(phase, radius_cm))
    return rms_deg(np.vstack(errs))


def leave_one_radius_out(
    sequences: Dataset | list[Demonstration],
    fit: Callable[[list[Demonstration]], PhaseModel],
    *,
    progress: Progress = _no_progress,
) -> dict[float, float]:
    """The leave-one-radius-out loop for any model: ``{inner radius: RMS [deg]}``.

    For every inner radius ``r``, ``fit`` gets the sequences of every other radius and
    :func:`held_out_rms_deg` measures the model on the sequences of ``r``.
    """
    seqs = as_demonstrations(sequences)
    radii = sorted({float(s.radius_cm) for s in seqs})
    if len(radii) < 3:
        raise DatasetError(f"leave-one-radius-out needs at least 3 radii, got {radii}")
    inner = radii[1:-1]
    out: dict[float, float] = {}
    for k, r in enumerate(inner):
        progress("evaluate", k / len(inner), f"leave-one-radius-out: without {r} cm")
        train = [s for s in seqs if float(s.radius_cm) != r]
        held = [s for s in seqs if float(s.radius_cm) == r]
        out[r] = held_out_rms_deg(fit(train), held, r)
    return out


def evaluate(
    construction: Construction,
    sequences: list[Demonstration],
    *,
    config: PaperConfig | StructuredConfig | None = None,
    loro: bool = True,
    progress: Progress = _no_progress,
    max_iter: int | None = None,
) -> Evaluation:
    """All metrics of one construction (``config`` = the one it was built with)."""
    t0 = time.perf_counter()
    m = construction.manifold
    radii = construction.radii_cm
    metrics: dict[str, float] = {
        "train_time_s": construction.train_time_s,
        "n_sequences": float(construction.n_sequences),
        "n_samples": float(construction.n_samples),
        "n_radii": float(len(radii)),
        "n_fits": float(construction.fits),
    }
    progress("evaluate", 0.0, "leave-one-out reconstruction error")
    metrics["loo_rms_deg"] = loo_rms_deg(m)
    jump, step = border_jump(m, radii)
    metrics["border_jump_deg"] = jump
    metrics["step_median_deg"] = step
    mono, step_frac, advance = monotonicity(m)
    metrics["monotonic_sequences"] = float(sum(mono.values()))
    metrics["monotonic_fraction"] = sum(mono.values()) / max(len(mono), 1)
    metrics["monotonic_step_fraction"] = step_frac
    metrics["phase_advance_mean"] = advance
    loro_errors: dict[float, float] = {}
    if loro and len(radii) >= 3:
        cfg = config
        if construction.method == "structured":
            # The same latent scale as the full model (not re-derived from the reduced radii).
            base = config if isinstance(config, StructuredConfig) else StructuredConfig()
            cfg = StructuredConfig(**{**base.__dict__, "radius_scale": m.radius_scale})
        t_loro = time.perf_counter()
        loro_errors = leave_one_radius_out(
            sequences,
            lambda train: (
                build(train, construction.method, cfg, max_iter=max_iter, min_per_radius=1).manifold
            ),
            progress=progress,
        )
        loro_time = time.perf_counter() - t_loro
        for r, e in loro_errors.items():
            metrics[f"loro_rms_deg_r{r:g}"] = e
        metrics["loro_rms_deg"] = float(np.mean(list(loro_errors.values())))
        metrics["loro_time_s"] = loro_time
    metrics["eval_time_s"] = time.perf_counter() - t0
    progress("evaluate", 1.0, "evaluation done")
    return Evaluation(construction.method, metrics, loro_errors, mono)


# --- presentation -------------------------------------------------------------------------
_LABELS: list[tuple[str, str, str]] = [
    ("loo_rms_deg", "LOO reconstruction [deg RMS]", "{:.2f}"),
    ("loro_rms_deg", "LORO generalisation, mean [deg RMS]", "{:.2f}"),
    ("border_jump_deg", "border jump 100%->0% [deg max]", "{:.2f}"),
    ("step_median_deg", "median cycle step (1%) [deg max]", "{:.2f}"),
    ("monotonic_fraction", "sequences with monotonic time", "{:.0%}"),
    ("monotonic_step_fraction", "forward time steps", "{:.1%}"),
    ("phase_advance_mean", "mean phase covered by a sequence", "{:.2f}"),
    ("train_time_s", "training time [s]", "{:.2f}"),
    ("loro_time_s", "LORO retraining time [s]", "{:.2f}"),
    ("n_samples", "samples", "{:.0f}"),
    ("n_sequences", "sequences", "{:.0f}"),
]


def format_metrics(metrics: dict[str, float]) -> list[tuple[str, str]]:
    rows = []
    for key, label, fmt in _LABELS:
        if key in metrics:
            rows.append((label, fmt.format(metrics[key])))
        if key == "loro_rms_deg":
            for k in sorted(k for k in metrics if k.startswith("loro_rms_deg_r")):
                rows.append(
                    (f"  LORO at r = {k.removeprefix('loro_rms_deg_r')} cm", f"{metrics[k]:.2f}")
                )
    return rows


def table_cells(
    evaluations: dict[str, dict[str, float]],
) -> tuple[list[str], dict[str, dict[str, str]]]:
    """Row labels (in first-seen order) and formatted cells [label][method]."""
    labels: list[str] = []
    cells: dict[str, dict[str, str]] = {}
    for method, metrics in evaluations.items():
        for label, value in format_metrics(metrics):
            if label not in labels:
                labels.append(label)
            cells.setdefault(label, {})[method] = value
    return labels, cells


def table(evaluations: dict[str, dict[str, float]]) -> str:
    """A markdown table: one row per metric, one column per method."""
    methods = list(evaluations)
    labels, cells = table_cells(evaluations)
    width = max(len(label) for label in labels) if labels else 6
    lines = [
        f"| {'metric':<{width}} | " + " | ".join(f"{m:>10}" for m in methods) + " |",
        f"| {'-' * width} | " + " | ".join("-" * 10 for _ in methods) + " |",
    ]
    for label in labels:
        lines.append(
            f"| {label:<{width}} | "
            + " | ".join(f"{cells[label].get(m, ''):>10}" for m in methods)
            + " |"
        )
    return "\n".join(lines)


def summary(metrics: dict[str, Any]) -> dict[str, float]:
    """The metrics as plain floats (JSON-able)."""
    return {k: float(v) for k, v in metrics.items()}
