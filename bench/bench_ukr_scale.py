"""How ``UKR.fit`` scales with N: fit time and peak memory, N = 1000 ... 20,000.

The data are a smooth synthetic 2-parameter family in D = 24 (``shared.ukr._synthetic``:
sequences of 40 samples, each with its own radius in [1.5, 3.5] and time warp, noise
0.02), fitted by ``UKR(n_components=2)`` with default settings (PCA initialisation with
its scale search, leave-one-out, L-BFGS up to 200 iterations), the measurement of issue
18.  Every N runs in a fresh subprocess, so its peak resident memory (``VmHWM``, not
``ru_maxrss``, which keeps the spawning process's size across ``exec``) is its own; ``tracemalloc`` is not used because it slows numpy's many small allocations.
Prints a markdown table and the growth exponent (least-squares slope of log time over
log N); no timings are asserted anywhere.

Run from the repository root::

    .venv/bin/python -m bench.run_all ukr_scale     # this table only
    .venv/bin/python -m bench.bench_ukr_scale 1000 5000 --kernel quartic

``main()`` returns the table as a string (and prints it), for ``bench/run_all.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from shared.util import rss_mb

SIZES = (1000, 2000, 5000, 10_000, 20_000)
D, N_PER_SEQUENCE = 24, 40
GOAL_N, GOAL_S, GOAL_MB = 10_000, 60.0, 2048.0
TIMEOUT_S = 1800
REPO = Path(__file__).resolve().parents[1]


def _data(n: int):
    from shared.ukr._synthetic import toy_sequences

    n_seq = n // N_PER_SEQUENCE
    radii = np.linspace(1.5, 3.5, n_seq)
    return toy_sequences(n_seq, N_PER_SEQUENCE, D, radii=radii, warp=0.5, noise=0.02, seed=3)


def _child(n: int, kernel: str) -> dict:
    """One fit in this process; returns its measurements."""
    from shared.ukr import UKR
    from shared.ukr import _objective as objective_module

    data = _data(n)
    calls: dict[str, list[float]] = {}
    call = objective_module._Problem.__call__

    def counted(self, X, *, with_gradient=True):
        t = time.perf_counter()
        out = call(self, X, with_gradient=with_gradient)
        calls.setdefault(self.last_method, []).append(time.perf_counter() - t)
        return out

    objective_module._Problem.__call__ = counted
    rss0 = rss_mb(field="VmHWM")
    c, t = time.process_time(), time.perf_counter()
    model = UKR(n_components=2, kernel=kernel).fit(data.Y, sequence_ids=data.sequence_ids)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return {
        "n": n,
        "kernel": kernel,
        "fit_s": wall,
        "cpu_s": cpu,
        "rss_mb": rss_mb(field="VmHWM"),
        "rss_before_mb": rss0,
        "n_iter": model.n_iter_,
        "objective_start": float(model.objective_history_[0]),
        "objective": model.objective_,
        "calls": {k: [len(v), float(sum(v))] for k, v in calls.items()},
    }


def _run(n: int, kernel: str) -> dict:
    """``_child`` in a fresh interpreter (its own peak memory), with a timeout."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "bench.bench_ukr_scale", "--child", str(n), "--kernel", kernel]
    try:
        out = subprocess.run(
            cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S, check=True
        )
    except subprocess.TimeoutExpired:
        return {"n": n, "kernel": kernel, "error": f"timed out after {TIMEOUT_S} s"}
    except subprocess.CalledProcessError as exc:
        tail = (exc.stderr or "").strip().splitlines()[-1:]
        return {"n": n, "kernel": kernel, "error": f"rc {exc.returncode}: {' '.join(tail)}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _slope(ns, ts) -> float:
    x, y = np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float))
    return float(np.polyfit(x, y, 1)[0]) if len(ns) >= 2 else math.nan


def _calls(r: dict) -> str:
    parts = []
    for method in ("dense", "blocked", "tiles"):
        if method in r["calls"]:
            count, seconds = r["calls"][method]
            parts.append(f"{method} {count} ({seconds:.1f} s)")
    return ", ".join(parts)


def table(results: list[dict]) -> str:
    lines = [
        "| N | kernel | fit [s] | CPU [s] | peak RSS [MB] | dense N x N buffers would be | "
        "iterations | objective | evaluations by path (time) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        dense_mb = 2 * r["n"] ** 2 * 8 / 2**20
        if "error" in r:
            lines.append(
                f"| {r['n']} | {r['kernel']} | {r['error']} | | | {dense_mb:.0f} MB | | | |"
            )
            continue
        lines.append(
            f"| {r['n']} | {r['kernel']} | {r['fit_s']:.1f} | {r['cpu_s']:.1f} | "
            f"{r['rss_mb']:.0f} (before fit {r['rss_before_mb']:.0f}) | {dense_mb:.0f} MB | "
            f"{r['n_iter']} | {r['objective_start']:.3g} -> {r['objective']:.4g} | {_calls(r)} |"
        )
    notes = []
    for kernel in dict.fromkeys(r["kernel"] for r in results):
        ok = [r for r in results if r["kernel"] == kernel and "error" not in r]
        if len(ok) >= 2:
            ns, ts = [r["n"] for r in ok], [r["fit_s"] for r in ok]
            big = [r for r in ok if r["n"] >= 5000]
            tail = ""
            if len(big) >= 2:
                tail = (
                    f" (N >= 5000: {_slope([r['n'] for r in big], [r['fit_s'] for r in big]):.2f})"
                )
            cpu = _slope(ns, [r["cpu_s"] for r in ok])
            notes.append(
                f"growth exponent ({kernel}): fit time ~ N^{_slope(ns, ts):.2f}{tail}; "
                f"CPU time ~ N^{cpu:.2f} (less disturbed by other processes)"
            )
        goal = [r for r in ok if r["n"] == GOAL_N]
        if goal:
            r = goal[0]
            met = r["fit_s"] < GOAL_S and r["rss_mb"] < GOAL_MB
            notes.append(
                f"goal N = {GOAL_N} under {GOAL_S:.0f} s and {GOAL_MB / 1024:.0f} GB ({kernel}): "
                f"{'met' if met else 'MISSED'} ({r['fit_s']:.1f} s, {r['rss_mb']:.0f} MB)"
            )
    return "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes)


def main(argv: list[str] | None = None) -> str:
    """Run every size in its own subprocess, print the markdown table and return it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sizes", nargs="*", type=int, default=list(SIZES))
    parser.add_argument("--kernel", action="append", choices=["gaussian", "quartic"])
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args([] if argv is None else argv)
    kernels = args.kernel or ["gaussian"]
    if args.child:
        print(json.dumps(_child(args.child, kernels[0])))
        return ""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    header = (
        f"### shared.ukr fit vs N: D = {D}, q = 2, default settings, sequences of "
        f"{N_PER_SEQUENCE}\n\nLoad average at start: {load:.1f} on {os.cpu_count()} cores. "
        "One subprocess per row; peak RSS includes the interpreter and libraries "
        "('before fit': after importing and generating the data).\n\n"
    )
    results = []
    for kernel in kernels:
        for n in args.sizes:
            results.append(_run(n, kernel))
            print(
                f"  N = {n} ({kernel}): {results[-1].get('fit_s', results[-1].get('error'))}",
                file=sys.stderr,
                flush=True,
            )
    text = header + table(results)
    print(text)
    return text


if __name__ == "__main__":
    main(sys.argv[1:])
