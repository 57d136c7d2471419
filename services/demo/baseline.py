"""The demo's baseline comparison: the contextual ProMP beside both manifolds.

* :func:`promp_leave_one_radius_out` - the trainer's generalisation metric
  (:func:`shared.evaluation.leave_one_radius_out`, the same folds, alignment and RMS)
  for the contextual ProMP of :mod:`shared.promp`;
* :func:`manifold_leave_one_radius_out` - the manifold's numbers on the same folds
  through the trainer's own ``build`` + ``evaluate``;
* :func:`turning_comparison` - every model's movement played open loop at the true
  radius through the physics service (:mod:`services.demo.playback`).

Example:
    >>> from shared.synthetic import make_dataset
    >>> errors = promp_leave_one_radius_out(make_dataset(seed=0))   # {2.0: ..., 2.5: ..., 3.0: ...}
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.demo.playback import play
from shared.capturn import CapTurnCycle
from shared.construction import METHODS, ConstructionError, build
from shared.dataset import Dataset, DatasetError, Demonstration, as_demonstrations
from shared.evaluation import evaluate, leave_one_radius_out
from shared.keys import DEFAULT_HAND
from shared.promp import ContextualProMP


def promp_leave_one_radius_out(
    dataset: Dataset | list[Demonstration],
    *,
    n_weights_per_dim: int = 12,
    n_components: int = 2,
    random_state: int = 0,
    **kwargs: Any,
) -> dict[float, float]:
    """Leave-one-radius-out RMS error [deg] of the contextual ProMP, per inner radius.

    Computed exactly like the trainer's ``loro_rms_deg_r<r>`` (see the module docstring);
    ``kwargs`` go to :class:`ContextualProMP`.
    """
    ContextualProMP(n_weights_per_dim, n_components, random_state=random_state, **kwargs)

    def fit(train: list[Demonstration]) -> ContextualProMP:
        return ContextualProMP(
            n_weights_per_dim, n_components, random_state=random_state, **kwargs
        ).fit(train)

    return leave_one_radius_out(dataset, fit)


@dataclass
class ManifoldLORO:
    """The manifold counterpart on the same folds, from the trainer's own evaluation."""

    method: str
    loro: dict[float, float]
    train_time_s: float
    loro_time_s: float
    metrics: dict[str, float]


def manifold_leave_one_radius_out(
    dataset: Dataset | list[Demonstration],
    method: str,
    config: Any = None,
    *,
    max_iter: int | None = None,
) -> ManifoldLORO:
    """Build the manifold with the trainer and evaluate it the trainer's way.

    This is ``shared.construction.build`` + ``shared.evaluation.evaluate``
    (including its choice of keeping the full model's radius scale for the structured
    folds), so the numbers are the ones the trainer stores with the manifold.
    """

    if method not in METHODS:
        raise ConstructionError(
            f"method must be one of {', '.join(METHODS)}, got {method!r}", "method"
        )
    seqs = as_demonstrations(dataset)
    if len({float(s.radius_cm) for s in seqs}) < 3:
        raise DatasetError("dataset needs at least 3 radii for leave-one-radius-out")
    c = build(seqs, method, config, max_iter=max_iter)
    ev = evaluate(c, seqs, config=config, max_iter=max_iter)
    return ManifoldLORO(
        method=method,
        loro=dict(ev.loro),
        train_time_s=float(c.train_time_s),
        loro_time_s=float(ev.metrics.get("loro_time_s", float("nan"))),
        metrics=dict(ev.metrics),
    )


# --- turning success, side by side ---------------------------------------------------------
def _cycle_s(seqs: list[Demonstration]) -> float:
    return float(np.mean([s.time_s[-1] - s.time_s[0] for s in seqs]))


def turning_comparison(
    session: Any,
    dataset: Dataset | list[Demonstration],
    *,
    cycles: int = 3,
    steps: int = 100,
    hand: str = DEFAULT_HAND,
    held_out: bool = True,
    demonstrator: bool = True,
    promp_kwargs: dict[str, Any] | None = None,
    manifold_methods: tuple[str, ...] = METHODS,
    max_iter: int | None = None,
) -> list[dict[str, Any]]:
    """Open-loop turning of each model's movement at the true radius, through the physics.

    For every radius of the dataset, the models fitted on all of it (``trained``); with
    ``held_out`` also, for every inner radius ``r``, the models fitted without the
    sequences of ``r`` (``held out``: the generalisation that LORO measures in joint
    space). Each movement is played with :func:`services.demo.playback.play` for ``cycles``
    cycles of the mean demonstration duration at that radius. ``demonstrator`` adds the
    scripted demonstrator's own cycle (``CapTurnCycle``) as a reference.

    The dataset should be one recorded through the physics (``manifolds record``):
    the synthetic datasets are not movements of the simulated hand.
    Rows: ``radius_cm, model, fit ("trained" / "held out" / "-"), turned_deg_per_cycle
    (mean), turned_deg_min (worst cycle), grasp_fraction, clamped_deg``.
    """
    from shared.construction import build

    seqs = as_demonstrations(dataset)
    by_radius: dict[float, list[Demonstration]] = {}
    for s in seqs:
        by_radius.setdefault(float(s.radius_cm), []).append(s)
    radii = sorted(by_radius)
    kwargs = dict(promp_kwargs or {})

    def models(train: list[Demonstration]) -> dict[str, Any]:
        out: dict[str, Any] = {"promp": ContextualProMP(**kwargs).fit(train)}
        for method in manifold_methods:
            out[method] = build(train, method, max_iter=max_iter).manifold
        return out

    rows: list[dict[str, Any]] = []

    def run(name: str, fit: str, r: float, phase: np.ndarray | None, q: np.ndarray) -> None:
        res = play(
            session, q, r, phases=phase, cycles=cycles, cycle_s=_cycle_s(by_radius[r]), hand=hand
        )
        rows.append(
            {
                "radius_cm": r,
                "model": name,
                "fit": fit,
                "turned_deg_per_cycle": res.mean_turned_deg,
                "turned_deg_min": min(res.turned_deg_per_cycle),
                "grasp_fraction": res.grasp_fraction,
                "clamped_deg": res.clamped_deg,
            }
        )

    full = models(seqs)
    for r in radii:
        if demonstrator:
            _, q = CapTurnCycle(cap_radius_cm=r).postures(rate_hz=50)
            run("demonstrator", "-", r, np.arange(len(q)) / len(q), q)
        for name, model in full.items():
            phase, q = model.trajectory(r, steps)
            run(name, "trained", r, phase, q)
    if held_out:
        for r in radii[1:-1]:
            for name, model in models([s for s in seqs if float(s.radius_cm) != r]).items():
                phase, q = model.trajectory(r, steps)
                run(name, "held out", r, phase, q)
    return rows


__all__ = [
    "ManifoldLORO",
    "manifold_leave_one_radius_out",
    "promp_leave_one_radius_out",
    "turning_comparison",
]
