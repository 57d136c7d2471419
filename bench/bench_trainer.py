"""Trainer: training time of both construction methods on the default dataset.

``make bench`` (or ``python -m bench.run_all trainer``). The dataset is
``MM_BENCH_DATASET`` if set, else ``data/demos.npz`` (``manifolds record``'s
default output), recorded first (in this process, ~40 s, the same bytes as
``manifolds record --out data/demos.npz``) if it does not exist yet.
Per method: the construction time (best of 3), the leave-one-radius-out
retraining time, and the headline metrics, with one BLAS thread (as the
trainer runs) and with the library's default pool for comparison.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REPEATS = 3


def _dataset():
    from services.datasource.local import LocalPhysics
    from services.datasource.recorder import record_dataset
    from shared.dataset import Dataset
    from shared.messages.demos import RecordRequest

    path = Path(os.environ.get("MM_BENCH_DATASET") or (REPO / "data" / "demos.npz"))
    if path.exists():
        return Dataset.load(path), str(path)
    print(f"recording the default dataset into {path} (once, ~40 s) ...", flush=True)
    t0 = time.perf_counter()
    default = RecordRequest()  # the defaults of `manifolds record` and the datasource
    dataset, _ = record_dataset(LocalPhysics(), default.radii_cm, default.sequences, default.seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    dataset.save(path)
    return dataset, f"{path} (recorded now in {time.perf_counter() - t0:.0f} s)"


def main() -> None:
    from shared.construction import build
    from shared.evaluation import evaluate
    from shared.ukr import limit_blas_threads

    ds, source = _dataset()
    n = sum(len(s) for s in ds.sequences)
    print(f"dataset: {source}: {len(ds.sequences)} sequences, {n} postures, radii {ds.radii}\n")
    print(
        "| method | BLAS threads | train [s] (best of 3) | LORO retrain [s] | LOO [deg] "
        "| LORO [deg] | border jump [deg] | monotonic |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for threads in (1, None):
        for method in ("paper", "structured"):
            with limit_blas_threads(threads):
                times = []
                for _ in range(REPEATS if threads == 1 else 1):
                    t0 = time.perf_counter()
                    c = build(ds, method)
                    times.append(time.perf_counter() - t0)
                ev = evaluate(c, ds.sequences) if threads == 1 else None
            label = "1" if threads == 1 else "default"
            if ev is None:
                print(f"| {method} | {label} | {min(times):.2f} | | | | | |", flush=True)
                continue
            m = ev.metrics
            print(
                f"| {method} | {label} | {min(times):.2f} | {m.get('loro_time_s', float('nan')):.2f} "
                f"| {m['loo_rms_deg']:.2f} | {m.get('loro_rms_deg', float('nan')):.2f} "
                f"| {m['border_jump_deg']:.2f} | {m['monotonic_fraction']:.0%} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
