"""Cap-turning trials per minute: the in-process runner and the bus runner (issues 15, 18),
each on one and on two workers.

``make bench`` (or ``python -m bench.run_all cap_evaluate``). The dataset is
``MM_BENCH_DATASET`` if set, else the default dataset recorded here in process
(``manifolds record`` defaults, seed 11, about a minute). Both manifolds are built from it;
then the same ``TRIALS`` seeded trials (``--perturb default``) of every method run
in process (``services.controller.cap.InProcess``: here, then on two worker processes) and
through a router, store and lockstep physics + controller pairs started here (``manifolds
evaluate --task cap-turning``'s bus runner: one pair, then two). Trials per minute of wall
time, and whether each run agrees with the first trial for trial.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from bench._procs import free_port, service

TRIALS = 2  # seeds per method through the bus
LOCAL_TRIALS = 8  # and in process (a worker process costs a few seconds to start)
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


def _timed(evaluate) -> tuple[float, dict]:
    """(wall time, {(method, seed): trial}) of one evaluation."""
    t0 = time.perf_counter()
    run = evaluate()
    wall = time.perf_counter() - t0
    return wall, {(t.method, t.seed): t for trials in run.results.values() for t in trials}


def main() -> None:
    from services.controller import cap
    from services.controller.evaluate_cap import evaluate_bus, evaluate_inprocess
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
    seeds = [SEED + i for i in range(TRIALS)]
    local_seeds = [SEED + i for i in range(LOCAL_TRIALS)]
    runs = {}
    for workers in (1, 2):
        runs[f"in-process, {workers} worker process(es)"] = _timed(
            lambda w=workers: evaluate_inprocess(
                manifolds, methods, local_seeds, settings, promp, workers=w
            )
        )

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
            service("services.physics", _pair(env, "rh0", "MM_PHYSICS"), "physics ready"),
            service("services.controller", _pair(env, "rh0", "MM_CONTROLLER"), "ready"),
            service("services.physics", _pair(env, "rh1", "MM_PHYSICS"), "physics ready"),
            service("services.controller", _pair(env, "rh1", "MM_CONTROLLER"), "ready"),
            open_session(BusSettings(connect=[endpoint])) as session,
        ):
            with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:
                for m, manifold in manifolds.items():
                    client.upload(f"cap-turning-{m}", manifold.to_dict(), method=m)
            for hands in (["rh0"], ["rh0", "rh1"]):
                runs[f"bus, {len(hands)} physics + controller pair(s)"] = _timed(
                    lambda h=hands: evaluate_bus(
                        session,
                        "cap-turning",
                        methods,
                        seeds,
                        settings,
                        promp,
                        hands=h,
                        min_workers=len(h),
                    )
                )
    (_, first), *_ = runs.values()
    print(f"dataset: {source}; {LOCAL_TRIALS} (in process) or {TRIALS} (bus) seeds x "
          f"{len(methods)} methods (seeds {SEED}.., --perturb default, 3 cycles)\n")  # fmt: skip
    print("| runner | trials | wall [s] | trials/min | the same trials as the first run |")
    print("| --- | --- | --- | --- | --- |")
    for label, (wall, trials) in runs.items():
        agree = sum(
            abs(t.net_rotation_deg - first[k].net_rotation_deg) < 1e-6
            and t.success == first[k].success
            for k, t in trials.items()
        )
        n = len(trials)
        print(f"| {label} | {n} | {wall:.1f} | {n / wall * 60:.1f} | {agree}/{n} |")


def _pair(env: dict[str, str], hand: str, prefix: str) -> dict[str, str]:
    """The environment of one lockstep pair's physics or controller for ``hand``."""
    extra = {"MM_PHYSICS_CLOCK": "lockstep"} if prefix == "MM_PHYSICS" else {}
    return dict(
        env,
        **extra,
        **{
            f"{prefix}_HAND": hand,
            "MM_BUS_INSTANCE": f"{hand}-{prefix.removeprefix('MM_').lower()}",
        },
    )


if __name__ == "__main__":
    main()
