"""Benchmark of ``shared.ukr`` on a problem the size of the paper's data.

N = 1000 postures, D = 24 joint angles, q = 2 latent dimensions, 25 sequences of 40
samples (5 radii x 5 demonstrations), synthetic (``shared.ukr._synthetic``).  Prints a
markdown table; no timings are asserted anywhere.

Run from the repository root::

    .venv/bin/python -m bench.bench_ukr
    .venv/bin/python bench/bench_ukr.py

``main()`` returns the table as a string (and prints it), for ``bench/run_all.py``.
The machine is shared: every timing is repeated and reported as a median (p50) and
either a minimum or a p99, so the noise is visible rather than averaged away.
"""

from __future__ import annotations

import os
import sys
import time
import tracemalloc
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from shared.ukr import UKR, limit_blas_threads, objective, objective_reference
from shared.ukr._blas import _find_libraries
from shared.ukr._objective import _Embedding, _Problem
from shared.ukr._synthetic import toy_sequences

N_SEQUENCES, N_PER_SEQUENCE, D = 25, 40, 24
RADII = (1.5, 2.0, 2.5, 3.0, 3.5)


def _data():
    data = toy_sequences(N_SEQUENCES, N_PER_SEQUENCE, D, radii=RADII, warp=0.5, noise=0.02, seed=3)
    X0 = np.column_stack([10.0 * data.tau, 4.0 * (data.r - 1.5)])  # the paper's initialisation
    return data, X0


def _times(fn, repeat: int, warmup: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and calling-thread CPU times [s] of ``repeat`` calls of ``fn``."""
    for _ in range(warmup):
        fn()
    wall, cpu = np.empty(repeat), np.empty(repeat)
    for i in range(repeat):
        c, t = time.thread_time(), time.perf_counter()
        fn()
        wall[i], cpu[i] = time.perf_counter() - t, time.thread_time() - c
    return wall, cpu


def _cpu(cpu: np.ndarray) -> str:
    return f"CPU {np.median(cpu) * 1e3:.2f} ms"


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.2f} ms"


def _peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def _problem(data, dtype) -> _Problem:
    return _Problem(
        data.Y,
        kernel="gaussian",
        leave_out=1,
        sequence_ids=data.sequence_ids,
        embedding=_Embedding(2, {}, {}),
        dtype=dtype,
    )


def run() -> list[tuple[str, str, str, str]]:
    """Measure everything; returns table rows ``(measurement, result, target, notes)``."""
    data, X0 = _data()
    Y, ids = data.Y, data.sequence_ids
    rows: list[tuple[str, str, str, str]] = []
    threads_default = [get() for get, _ in _find_libraries()]

    with limit_blas_threads(1):
        p64, p32 = _problem(data, np.float64), _problem(data, np.float32)
        t64, t64_cpu = _times(lambda: p64(X0), 40)
        t32, t32_cpu = _times(lambda: p32(X0), 40)
        t_public, _ = _times(lambda: objective(X0, Y, sequence_ids=ids), 10)
        t_ref, t_ref_cpu = _times(lambda: objective_reference(X0, Y, sequence_ids=ids), 3)
        v64, g64 = p64(X0)
        v32, g32 = p32(X0)
        vr, gr = objective_reference(X0, Y, sequence_ids=ids)
    ratio = np.median(t_ref) / np.median(t64)
    rows += [
        (
            "objective + gradient, float64 (as L-BFGS calls it)",
            f"p50 {_ms(np.median(t64))}, min {_ms(t64.min())}; {_cpu(t64_cpu)}",
            "<= 20 ms",
            f"{ratio:.0f}x faster than the plain reference (p50 {_ms(np.median(t_ref))}; "
            f"CPU ratio {np.median(t_ref_cpu) / np.median(t64_cpu):.0f}x)",
        ),
        (
            "objective + gradient, float32",
            f"p50 {_ms(np.median(t32))}, min {_ms(t32.min())}; {_cpu(t32_cpu)}",
            "",
            f"value rel. err {abs(v32 - v64) / v64:.1e}, "
            f"gradient max err {np.abs(g32 - g64).max() / np.abs(g64).max():.1e} (rel. to max)",
        ),
        (
            "objective() public call (incl. set-up, fresh buffers)",
            f"p50 {_ms(np.median(t_public))}",
            "",
            f"fast vs reference: value rel. diff {abs(v64 - vr) / vr:.1e}, "
            f"gradient {np.abs(g64 - gr).max() / np.abs(gr).max():.1e}",
        ),
    ]
    if threads_default and max(threads_default) > 1:
        t_mt, _ = _times(lambda: p64(X0), 20)
        rows.append(
            (
                f"objective + gradient, float64, {max(threads_default)} BLAS threads",
                f"p50 {_ms(np.median(t_mt))}, min {_ms(t_mt.min())}",
                "",
                "the library defaults to 1 thread (blas_threads=1)",
            )
        )
    mem = {
        name: _peak_mb(fn)
        for name, fn in (
            ("float64", lambda: _problem(data, np.float64)(X0)),
            ("float32", lambda: _problem(data, np.float32)(X0)),
            ("reference", lambda: objective_reference(X0, Y, sequence_ids=ids)),
        )
    }
    rows.append(
        (
            "peak memory of one evaluation",
            f"{mem['float64']:.0f} MB (float64), {mem['float32']:.0f} MB (float32)",
            "",
            f"reference {mem['reference']:.0f} MB; fast keeps two N x N buffers",
        )
    )

    fits = {}
    for dtype in ("float64", "float32"):
        c, t = time.thread_time(), time.perf_counter()
        fits[dtype] = UKR(init="given", dtype=dtype).fit(Y, X0=X0, sequence_ids=ids)
        fits[dtype + "_s"] = time.perf_counter() - t
        fits[dtype + "_cpu"] = time.thread_time() - c
    m = fits["float64"]
    rows.append(
        (
            "fit (q = 2, both dims free, max_iter = 200)",
            f"{fits['float64_s']:.2f} s (float64), {fits['float32_s']:.2f} s (float32); "
            f"CPU {fits['float64_cpu']:.2f} s / {fits['float32_cpu']:.2f} s",
            "< 5 s",
            f"{m.n_iter_} / {fits['float32'].n_iter_} iterations; objective "
            f"{m.objective_history_[0]:.3g} -> {m.objective_:.3g} / {fits['float32'].objective_:.3g}",
        )
    )

    rng = np.random.default_rng(1)
    Yq = Y + 0.01 * rng.normal(size=Y.shape)
    one = [_times(lambda y=y: m.transform(y), 1, warmup=0) for y in Yq[:, None, :]]  # 1000 x (1, D)
    t_one = np.array([wall[0] for wall, _ in one])
    cpu_one = np.array([cpu[0] for _, cpu in one])
    t_batch, t_batch_cpu = _times(lambda: m.transform(Yq), 5)
    Xq = m.transform(Yq)
    t_inv, t_inv_cpu = _times(lambda: m.inverse_transform(Xq), 20)
    t_inv1, _ = _times(lambda: m.inverse_transform(Xq[:1]), 200)
    rows += [
        (
            "transform, one posture (1000 postures)",
            f"p50 {_ms(np.median(t_one))}, p99 {_ms(np.percentile(t_one, 99))}; "
            f"CPU p50 {_ms(np.median(cpu_one))}, p99 {_ms(np.percentile(cpu_one, 99))}",
            "p50 < 0.5 ms",
            f"max {_ms(t_one.max())}",
        ),
        (
            "transform, batch of 1000",
            f"p50 {_ms(np.median(t_batch))}, min {_ms(t_batch.min())}; {_cpu(t_batch_cpu)}",
            "",
            f"{np.median(t_batch) / len(Yq) * 1e6:.0f} us per posture",
        ),
        (
            "inverse_transform, 1000 points",
            f"p50 {_ms(np.median(t_inv))}, min {_ms(t_inv.min())}; {_cpu(t_inv_cpu)}",
            "< 5 ms",
            f"one point: p50 {np.median(t_inv1) * 1e6:.0f} us",
        ),
    ]
    if threads_default and max(threads_default) > 1:
        m.set_params(blas_threads=None)  # OpenBLAS as configured
        t_one_mt = np.array(
            [_times(lambda y=y: m.transform(y), 1, warmup=0)[0][0] for y in Yq[:300, None, :]]
        )
        t_batch_mt, _ = _times(lambda: m.transform(Yq), 3)
        m.set_params(blas_threads=1)
        rows.append(
            (
                f"transform with {max(threads_default)} BLAS threads (blas_threads=None)",
                f"one posture p50 {_ms(np.median(t_one_mt))}, "
                f"batch of 1000 p50 {_ms(np.median(t_batch_mt))}",
                "",
                f"batch {np.median(t_batch_mt) / np.median(t_batch):.1f}x the 1-thread time",
            )
        )
    return rows


def _table(rows) -> str:
    lines = ["| measurement | result | target | notes |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


def main() -> str:
    """Run the benchmark, print the markdown table and return it."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    header = (
        f"### shared.ukr: N = {N_SEQUENCES * N_PER_SEQUENCE}, D = {D}, q = 2 "
        f"({N_SEQUENCES} sequences of {N_PER_SEQUENCE})\n\n"
        f"Load average at start: {load:.1f} on {os.cpu_count()} cores. Wall-clock times "
        "include time descheduled by other processes; CPU = the calling thread's CPU time "
        "(all the work, with one BLAS thread).\n\n"
    )
    table = header + _table(run())
    print(table)
    return table


if __name__ == "__main__":
    main()
