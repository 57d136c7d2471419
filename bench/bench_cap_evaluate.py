"""Cap-turning trials per minute: the in-process runner and the bus runner (issue 15).

``make bench`` (or ``python -m bench.run_all cap_evaluate``). The dataset is
``MM_BENCH_DATASET`` if set, else the default dataset recorded here in process
(``manifolds record`` defaults, seed 11, about a minute). Both manifolds are built from it;
then the same ``TRIALS`` seeded trials (``--perturb default``) of every method run
in process (``services.controller.cap.InProcess``) and through a router, store, lockstep
physics and controller started here (``manifolds evaluate --task cap-turning``'s bus
runner). Trials per minute of wall time, and whether the two agree trial for trial.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from bench._procs import free_port, service

TRIALS = 2
SEED = 1000


def _dataset():
    from shared.dataset import Dataset

    path = os.environ.get("MM_BENCH_DATASET")
    if path:
        return Dataset.load(path), path
    from services.datasource.local import LocalPhysics
    from services.datasource.recorder import record_dataset
    from shared.messages.demos import RecordRequest

    d = RecordRequest()
    dataset, _ = record_dataset(LocalPhysics(), d.radii_cm, d.sequences, 11)
    return dataset, "recorded here (record defaults, seed 11)"


def _run(backend, methods, settings, promp) -> tuple[float, list]:
    from services.controller import cap

    t0 = time.perf_counter()
    trials = [cap.run_trial(backend, SEED + i, m, settings, promp)
              for m in methods for i in range(TRIALS)]  # fmt: skip
    return time.perf_counter() - t0, trials


def main() -> None:
    from services.controller import cap
    from shared.bus import open_session
    from shared.construction import build
    from shared.promp import ContextualProMP
    from shared.settings import BusSettings
    from shared.store_client import StoreClient
    from shared.ukr import limit_blas_threads

    dataset, source = _dataset()
    with limit_blas_threads(1):
        manifolds = {m: build(dataset, m).manifold for m in ("paper", "structured")}
    promp = ContextualProMP().fit(dataset)
    settings = cap.TrialSettings(perturb="default", cycles=3,
                                 demonstrated=cap.demonstrated_degrees(dataset))  # fmt: skip
    methods = list(cap.METHODS)
    local_s, local = _run(cap.InProcess(manifolds), methods, settings, promp)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base["PYTHONUNBUFFERED"] = "1"
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(base, MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint,
                   MM_STORE_PORT=str(port), MM_STORE_URL=f"http://127.0.0.1:{port}",
                   MM_STORE_DATA_DIR=str(Path(tmp) / "store"), MM_STORE_BUS="false")  # fmt: skip
        with (
            service("services.cli.router", env, "router ready"),
            service("services.store", env, "store ready"),
            service("services.physics", dict(env, MM_PHYSICS_CLOCK="lockstep"), "physics ready"),
            service("services.controller", env, "ready"),
            open_session(BusSettings(connect=[endpoint])) as session,
        ):
            with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:
                for m, manifold in manifolds.items():
                    client.upload(f"cap-turning-{m}", manifold.to_dict(), method=m)
            bus_s, bus = _run(cap.Bus(session, "rh", "cap-turning"), methods, settings, promp)
    agree = sum(
        abs(a.net_rotation_deg - b.net_rotation_deg) < 1e-6 and a.success == b.success
        for a, b in zip(local, bus, strict=True)
    )
    n = len(local)
    print(f"dataset: {source}; {TRIALS} trials x {len(methods)} methods "
          f"(seeds {SEED}.., --perturb default, 3 cycles)\n")  # fmt: skip
    print("| runner | trials | wall [s] | trials/min | agree with in-process |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| in-process | {n} | {local_s:.1f} | {n / local_s * 60:.1f} | - |")
    print(f"| bus (lockstep physics, controller service) | {n} | {bus_s:.1f} | "
          f"{n / bus_s * 60:.1f} | {agree}/{n} |")  # fmt: skip


if __name__ == "__main__":
    main()
