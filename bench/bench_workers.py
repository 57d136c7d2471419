"""Door trials per minute on 1 and 2 physics worker pairs, and the same outcomes on both.

A real router and two lockstep door physics services (hands ``rh0``, ``rh1``); the
evaluation's own trial pool (``services.controller.evaluate.evaluate``, what
``manifolds evaluate --task door-opening`` runs) in this process, with the manifold built
from the 25 human demonstrations (closed loop: one step request per env step) and two
open-loop baselines (the whole plan in two requests). The same seeds run first on ``rh0``
alone, then on whichever of ``rh0`` and ``rh1`` is free; every trial's outcome and every
step's joint positions must be equal. The evaluator's CPU time per trial (this process:
the policies, the client, decoding the states) says how many workers one evaluation can
keep busy.

Run: ``make bench`` or ``.venv/bin/python -m bench.run_all workers``;
``MM_BENCH_WORKERS_TRIALS`` seeds per method (default 10).
"""

from __future__ import annotations

import os
import time

import numpy as np

from bench._procs import free_port, service

METHODS = ["manifold-human", "replay-nearest", "promp"]
HANDS = ["rh0", "rh1"]


def main() -> None:
    from services.controller import door as door_methods
    from services.controller.evaluate import evaluate
    from shared import bus, dapg, tasks
    from shared.door_learning import VENDORED_FILE, build_manifold, prepare
    from shared.physics_workers import PhysicsWorkers
    from shared.settings import BusSettings
    from shared.tasks import door_opening as door

    n = int(os.environ.get("MM_BENCH_WORKERS_TRIALS", "10"))
    seeds = list(range(2000, 2000 + n))
    demos = prepare(dapg.load(tasks.get(door.TASK).demonstrations / VENDORED_FILE))
    policies = door_methods.policies({"manifold-human": build_manifold(demos)}, demos, METHODS)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base.update(MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint, PYTHONUNBUFFERED="1")

    def physics(hand: str):
        env = dict(base, MM_PHYSICS_HAND=hand, MM_PHYSICS_TASK=door.TASK,
                   MM_PHYSICS_CLOCK="lockstep", MM_BUS_INSTANCE=f"bench-{hand}")  # fmt: skip
        return service("services.physics", env, "physics ready")

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"(load average at start: {load:.2f} on {os.cpu_count()} cores; "
          f"{n} seeds x {len(METHODS)} methods: {', '.join(METHODS)})\n")  # fmt: skip
    runs = {}
    with (
        service("services.cli.router", base, "router ready"),
        physics(HANDS[0]),
        physics(HANDS[1]),
        bus.open_session(BusSettings(connect=[endpoint])) as session,
    ):
        for pairs in (1, 2):
            with PhysicsWorkers(session, door.TASK, hands=HANDS[:pairs]) as source:
                evaluate(session, source, policies, seeds[:1], min_workers=pairs)  # warm-up
                c0, t0 = time.process_time(), time.perf_counter()
                run = evaluate(session, source, policies, seeds, min_workers=pairs)
                runs[pairs] = (time.perf_counter() - t0, time.process_time() - c0, run)
    same = all(
        a.summary() == b.summary() and np.array_equal(a.qpos, b.qpos)
        for m in METHODS
        for a, b in zip(runs[1][2].results[m], runs[2][2].results[m], strict=True)
    )
    print("| worker pairs | trials | wall s | trials/min | speed-up | evaluator CPU s/trial | "
          "trials per worker | per-trial outcomes as with 1 pair |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---|---|")
    for pairs, (seconds, cpu, run) in runs.items():
        trials = sum(run.workers.values())
        per = ", ".join(f"{h} {k}" for h, k in run.workers.items())
        print(f"| {pairs} | {trials} | {seconds:.1f} | {60 * trials / seconds:.0f} | "
              f"{runs[1][0] / seconds:.2f}x | {cpu / trials:.3f} | {per} | "
              f"{'yes' if same or pairs == 1 else 'NO'} |")  # fmt: skip
    if not same:
        raise AssertionError("per-trial outcomes differ between 1 and 2 worker pairs")


if __name__ == "__main__":
    main()
