"""Store request latency and throughput over real HTTP (uvicorn subprocess, SQLite).

``make bench`` (or ``python -m bench.run_all store``): uploads a synthetic
cap-turning manifold (5 radii x 5 sequences x 40 postures = 1000 samples), then
measures ``POST /manifolds/{name}/evaluate`` and ``/project`` with 100 points
per request: p50/p99 latency of sequential requests, and requests per second
with 8 concurrent clients.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
POINTS = 100
SEQUENTIAL = 200
CLIENTS = 8
CONCURRENT_S = 5.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _model_document() -> tuple[dict, np.ndarray]:
    from shared.ukr import UKR

    rng = np.random.default_rng(0)
    radii = (1.5, 2.0, 2.5, 3.0, 3.5)
    t = np.arange(40) / 40
    X = np.array([[ti, r] for r in radii for _ in range(5) for ti in t])
    phase = rng.uniform(0, 2 * np.pi, 24)
    Y = (
        0.5 * np.sin(2 * np.pi * X[:, :1] + phase)
        + 0.1 * X[:, 1:2]
        + rng.normal(0, 0.01, (len(X), 24))
    )
    seq = np.repeat(np.arange(25), 40)
    model = UKR(n_components=2, init="given", max_iter=0).fit(Y, X0=X, sequence_ids=seq)
    return model.to_dict(), Y


def _percentiles(samples: list[float]) -> tuple[float, float]:
    arr = np.asarray(samples) * 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def main() -> None:
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
        env.update(
            MM_STORE_DATABASE_URL=f"sqlite:///{tmp}/bench.sqlite3",
            MM_STORE_PORT=str(port),
            MM_STORE_BUS="false",
            MM_STORE_LOG_LEVEL="warning",
        )
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.store"], env=env, cwd=REPO,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            _run(url, proc)
        finally:
            proc.terminate()
            proc.wait(timeout=15)


def _run(url: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("the store did not start")
        time.sleep(0.1)
    doc, Y = _model_document()
    body = {"name": "bench", "task": "cap-turning", "method": "paper", "model": doc, "metrics": {}}
    t0 = time.perf_counter()
    r = httpx.post(f"{url}/manifolds", json=body, timeout=60)
    r.raise_for_status()
    upload_ms = (time.perf_counter() - t0) * 1e3
    rng = np.random.default_rng(1)
    latent = np.column_stack([rng.uniform(0, 1, POINTS), rng.uniform(1.5, 3.5, POINTS)]).tolist()
    postures = Y[rng.choice(len(Y), POINTS)].tolist()
    ops = {
        "evaluate": ("/manifolds/bench/evaluate", {"latent": latent}),
        "project": ("/manifolds/bench/project", {"postures": postures}),
    }
    rows = []
    for op, (path, payload) in ops.items():
        with httpx.Client(base_url=url, timeout=30) as c:
            for _ in range(10):  # warm-up (model cache, connections)
                c.post(path, json=payload).raise_for_status()
            times = []
            for _ in range(SEQUENTIAL):
                t = time.perf_counter()
                c.post(path, json=payload).raise_for_status()
                times.append(time.perf_counter() - t)
        p50, p99 = _percentiles(times)
        rps = _concurrent(url, path, payload)
        rows.append((op, p50, p99, rps))
    print(f"{POINTS} points per request; {SEQUENTIAL} sequential requests for the latencies; "
          f"{CLIENTS} concurrent clients for {CONCURRENT_S:.0f} s for the rate. "
          f"Model: 1000 samples x 24 joints, SQLite. Upload: {upload_ms:.0f} ms.\n")  # fmt: skip
    print("| operation | p50 [ms] | p99 [ms] | requests/s (8 clients) |")
    print("| --- | ---: | ---: | ---: |")
    for op, p50, p99, rps in rows:
        print(f"| {op} | {p50:.1f} | {p99:.1f} | {rps:.0f} |")


def _concurrent(url: str, path: str, payload: dict) -> float:
    counts = [0] * CLIENTS
    stop = time.perf_counter() + CONCURRENT_S

    def worker(i: int) -> None:
        with httpx.Client(base_url=url, timeout=30) as c:
            while time.perf_counter() < stop:
                c.post(path, json=payload).raise_for_status()
                counts[i] += 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(i,)) for i in range(CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(counts) / (time.perf_counter() - t0)


if __name__ == "__main__":
    main()
