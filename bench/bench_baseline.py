"""Baseline: the contextual ProMP against both manifold constructions (issue 9's comparison).

``make bench`` (or ``python -m bench.run_all baseline``; ``python -m bench.bench_baseline``).
The dataset is ``MM_BENCH_DATASET`` if set, else the synthetic default-like dataset
(``shared.synthetic``: 5 radii x 5 sequences of 30-45 postures, seed 0). Per method:
the fit on the whole dataset (best of 3 for the ProMP; the trainer's own
``train_time_s`` for the manifolds) and the leave-one-radius-out error of every inner
radius, all computed the trainer's way (``shared.promp``), with one BLAS thread.

``python -m bench.bench_baseline --turning DATASET.npz`` also plays every model's
movement at the true radius through a lockstep physics service (its own router and
``services.physics`` subprocesses) and prints the degrees turned per cycle: the
"turning success" table. It needs a dataset recorded through the physics
(``manifolds record``); synthetic postures are not movements of the simulated hand.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from bench._procs import free_port, service

REPEATS = 3
PROMP_VARIANTS = ((12, 1), (12, 2), (12, 3))  # (n_weights_per_dim, n_components)


def _dataset(path: str | None = None):
    from shared.dataset import Dataset
    from shared.synthetic import make_dataset

    path = path or os.environ.get("MM_BENCH_DATASET")
    if path:
        return Dataset.load(path), str(path)
    return make_dataset(seed=0), "synthetic default-like (shared.synthetic, seed 0)"


def _row(name: str, fit_s: float, loro: dict[float, float], radii: list[float]) -> str:
    cells = " | ".join(f"{loro[r]:.2f}" for r in radii)
    return f"| {name} | {fit_s:.3f} | {cells} | {np.mean(list(loro.values())):.2f} |"


def loro_table(ds) -> str:
    from services.demo.baseline import manifold_leave_one_radius_out, promp_leave_one_radius_out
    from shared.promp import ContextualProMP
    from shared.ukr import limit_blas_threads

    inner = ds.radii[1:-1]
    lines = [
        "| method | fit [s] | " + " | ".join(f"LORO r={r:g} [deg]" for r in inner) + " | mean |",
        "| --- | --- | " + " | ".join("---" for _ in inner) + " | --- |",
    ]
    with limit_blas_threads(1):
        for nw, nc in PROMP_VARIANTS:
            times = []
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                ContextualProMP(nw, nc).fit(ds)
                times.append(time.perf_counter() - t0)
            loro = promp_leave_one_radius_out(ds, n_weights_per_dim=nw, n_components=nc)
            lines.append(
                _row(f"contextual ProMP ({nw} w/joint, {nc} comp.)", min(times), loro, inner)
            )
        for method in ("paper", "structured"):
            res = manifold_leave_one_radius_out(ds, method)
            lines.append(_row(f"manifold, {method}", res.train_time_s, res.loro, inner))
    return "\n".join(lines)


# --- turning through the physics --------------------------------------------------------------
def turning_table(ds, cycles: int = 3) -> str:
    from services.demo.baseline import turning_comparison
    from shared import bus
    from shared.settings import BusSettings
    from shared.ukr import limit_blas_threads

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base.update(MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint, PYTHONUNBUFFERED="1")
    hand = "bench-baseline"
    env = dict(base, MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_HAND=hand)
    with (
        service("services.cli.router", base, "router ready"),
        bus.open_session(BusSettings(connect=[endpoint])) as session,
        service("services.physics", env, "physics ready"),
        limit_blas_threads(1),
    ):
        rows = turning_comparison(session, ds, cycles=cycles, hand=hand)
    lines = [
        "| r [cm] | movement | fitted on r? | turned [deg/cycle] | worst cycle [deg] "
        "| grasp fraction | clamped [deg] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        lines.append(
            f"| {row['radius_cm']:g} | {row['model']} | {row['fit']} "
            f"| {row['turned_deg_per_cycle']:.1f} | {row['turned_deg_min']:.1f} "
            f"| {row['grasp_fraction']:.2f} | {row['clamped_deg']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m bench.bench_baseline", description=__doc__)
    p.add_argument("--dataset", help="dataset file (.npz); default MM_BENCH_DATASET or synthetic")
    p.add_argument(
        "--turning",
        metavar="DATASET",
        help="also play every model through a lockstep physics service (recorded dataset)",
    )
    p.add_argument("--cycles", type=int, default=3, help="cycles per playback (3)")
    args = p.parse_args([] if argv is None else argv)
    ds, source = _dataset(args.dataset)
    n = sum(len(s) for s in ds.sequences)
    print(f"dataset: {source}: {len(ds.sequences)} sequences, {n} postures, radii {ds.radii}\n")
    print(loro_table(ds), flush=True)
    if args.turning:
        tds, tsource = _dataset(args.turning)
        print(f"\nturning, open loop, {args.cycles} cycles per playback: {tsource}\n")
        print(turning_table(tds, args.cycles), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
