"""Grasp and turn at many radii in-process, checked against the controller's goals.

    python -m services.controller.sweep --dataset data/demos.npz [--methods paper structured]
        [--radii 1.5 1.75 ...] [--cycles 3] [--seed 0] [--paper-radius-scale 1] [--json]

Builds both manifolds from the dataset (the trainer's default configurations),
then runs the whole controller procedure (:class:`~.runner.TurnRunner`) on the
physics logic in this process (:class:`~.local.LocalHandLink`: no Zenoh, the
same physics, deterministic, about a second per radius) and prints, per
radius, the estimate and the degrees per cycle against the goals of issue 8:
the estimate within 0.2 cm, every cycle turned forward, and every cycle at
least 60 % of what the demonstrations turned at the nearest trained radius
(the larger of the two where two are equally near). The bus path
(``manifolds turn``, ``manifolds demo``) adds real-time physics and transport;
this is the tool for tuning the procedure.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from services.controller.grasp_phases import find_grasp_phases
from services.controller.local import LocalHandLink
from services.controller.runner import ControllerError, TurnRunner
from services.controller.settings import ControllerSettings
from shared.construction import METHODS, PaperConfig, build
from shared.dataset import Dataset
from shared.scene import SceneParams
from shared.tasks.cap_turning import TURN_RADII_CM, TURNED_DEG
from shared.ukr import limit_blas_threads

RADII = TURN_RADII_CM
RADIUS_TOLERANCE_CM = 0.2
DEGREES_FRACTION = 0.6


@dataclass
class Row:
    radius_cm: float
    estimated_cm: float | None
    turn_radius_cm: float | None
    degrees: list[float]
    needed_deg: float
    error: str | None = None

    @property
    def radius_ok(self) -> bool:
        return self.estimated_cm is not None and (
            abs(self.estimated_cm - self.radius_cm) <= RADIUS_TOLERANCE_CM + 1e-9
        )

    @property
    def forward(self) -> bool:
        return bool(self.degrees) and all(d > TURNED_DEG for d in self.degrees)

    @property
    def degrees_ok(self) -> bool:
        return bool(self.degrees) and min(self.degrees) >= self.needed_deg


def demonstrated_degrees(dataset: Dataset) -> dict[float, float]:
    """Mean cap degrees of one demonstration, per trained radius."""
    out: dict[float, list[float]] = {}
    for s in dataset.sequences:
        out.setdefault(float(s.radius_cm), []).append(float(np.degrees(s.cap_angle[-1])))
    return {r: float(np.mean(v)) for r, v in sorted(out.items())}


def needed_degrees(radius: float, demonstrated: dict[float, float]) -> float:
    gap = min(abs(r - radius) for r in demonstrated)
    nearest = [d for r, d in demonstrated.items() if abs(abs(r - radius) - gap) < 1e-9]
    return DEGREES_FRACTION * max(nearest)


def sweep(
    manifold, radii, cycles: int, demonstrated, settings, seed: int = 0, log=None, delay: int = 0
):
    phases = find_grasp_phases(manifold)
    rows = []
    for r in radii:
        t0 = time.perf_counter()
        need = needed_degrees(r, demonstrated)
        try:
            res = TurnRunner(LocalHandLink(r, seed=seed, delay_states=delay), settings).run(
                manifold, name=manifold.method, version=None, periodic=manifold.is_periodic,
                phase_pre=phases.pre, phase_contact=phases.contact,
                radius_range=manifold.radius_range, cycles=cycles,
            )  # fmt: skip
            row = Row(r, res.estimated_radius_cm, res.turn_radius_cm, res.degrees_per_cycle, need)
        except ControllerError as exc:
            row = Row(r, None, None, [], need, error=str(exc))
        rows.append(row)
        if log:
            log(f"{manifold.method}: r = {r:g} cm done in {time.perf_counter() - t0:.1f} s")
    return rows


def table(method: str, rows: list[Row]) -> str:
    lines = [
        f"### {method}",
        "",
        "| r [cm] | estimated [cm] | error [cm] | turned at [cm] | deg per cycle | needed "
        "[deg] | radius | forward | degrees |",
        "| ---: | ---: | ---: | ---: | --- | ---: | :-: | :-: | :-: |",
    ]
    for w in rows:
        if w.error:
            lines.append(f"| {w.radius_cm:g} | — | — | — | {w.error} | {w.needed_deg:.1f} "
                         "| no | no | no |")  # fmt: skip
            continue
        degs = " / ".join(f"{d:.1f}" for d in w.degrees)
        yes = {True: "yes", False: "**no**"}
        lines.append(
            f"| {w.radius_cm:g} | {w.estimated_cm:.2f} | {w.estimated_cm - w.radius_cm:+.2f} "
            f"| {w.turn_radius_cm:.2f} | {degs} | {w.needed_deg:.1f} | {yes[w.radius_ok]} "
            f"| {yes[w.forward]} | {yes[w.degrees_ok]} |"
        )
    n = len(rows)
    lines += [
        "",
        f"radius within {RADIUS_TOLERANCE_CM} cm: {sum(w.radius_ok for w in rows)}/{n}; "
        f"forward every cycle: {sum(w.forward for w in rows)}/{n}; "
        f">= {DEGREES_FRACTION:.0%} of the demonstrations: {sum(w.degrees_ok for w in rows)}/{n}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m services.controller.sweep", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--dataset", required=True, help="dataset file (.npz, docs/dataset.md)")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    p.add_argument("--radii", nargs="+", type=float, default=list(RADII), metavar="CM")
    p.add_argument("--cycles", type=int, default=3)
    p.add_argument("--seed", type=int, default=0, help="scene seed (start-posture jitter)")
    p.add_argument(
        "--paper-radius-scale", type=float, default=1.0, metavar="S",
        help="latent units per cm of the paper construction's radius (1 = the paper: cm)",
    )  # fmt: skip
    p.add_argument(
        "--delay", type=int, default=0, metavar="STATES",
        help="commands take effect this many states (2 ms each) late, like transport latency",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(argv)
    if args.cycles < 1:
        p.error("--cycles must be >= 1")
    if not 0 <= args.delay <= 500:
        p.error("--delay must be within 0..500 states")
    if not args.paper_radius_scale > 0:
        p.error("--paper-radius-scale must be > 0")
    for r in args.radii:  # refuse a radius the scene cannot build before any work
        try:
            SceneParams(cap_radius_cm=r)
        except ValueError as exc:
            p.error(f"--radii: {exc}")
    try:
        dataset = Dataset.load(args.dataset)
    except (OSError, ValueError) as exc:
        print(f"error: cannot read dataset {args.dataset}: {exc}", file=sys.stderr)
        return 2
    settings = ControllerSettings()
    demonstrated = demonstrated_degrees(dataset)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    out = {}
    for method in args.methods:
        log(f"{method}: building the manifold from {len(dataset.sequences)} sequences")
        with limit_blas_threads(1):
            config = (
                PaperConfig(radius_scale=args.paper_radius_scale) if method == "paper" else None
            )
            manifold = build(dataset, method, config).manifold
        try:
            rows = sweep(
                manifold,
                args.radii,
                args.cycles,
                demonstrated,
                settings,
                args.seed,
                log,
                args.delay,
            )
        except ValueError as exc:  # e.g. a radius the scene cannot build
            print(f"error: {exc}", file=sys.stderr)
            return 2
        out[method] = rows
    if args.json:
        print(json.dumps({m: [vars(w) for w in rows] for m, rows in out.items()}, indent=2))
    else:
        print("demonstrated deg per sequence: "
              + ", ".join(f"{r:g} cm {d:.1f}" for r, d in demonstrated.items()))  # fmt: skip
        for method, rows in out.items():
            print()
            print(table(method, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
