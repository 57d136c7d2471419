"""``manifolds evaluate``: seeded, randomised trials of every method through physics.

``--task cap-turning``: :mod:`services.controller.evaluate_cap`.

``--task door-opening``: each trial is one env episode (200 steps of 10 ms) with the door
where the env's own reset draws it for that seed; every method runs the same seeds. The
trials go to whichever physics worker is free (:mod:`shared.trial_pool`): every lockstep
physics service of the task on the bus, found by its liveliness token and info queryable
(:mod:`shared.physics_workers`), on this machine or another (docs/deploy.md). A trial is a
pure function of (method, seed, the run's policies), so the outcomes are the same whatever
the number of workers. The manifold comes from the store (``--manifold``, by
default the name ``manifolds train --task door-opening`` stores it under); the baselines
are built from the same 25 demonstrations at start. A success rate comes with its 95 %
Wilson interval.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import re
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.controller import cap, evaluate_cap
from services.controller import door as door_methods
from shared import dapg, keys, tasks
from shared.bus import BusError, open_session
from shared.door_learning import VENDORED_FILE, prepare
from shared.errors import ManifoldsError
from shared.local_physics import LocalTaskPhysics
from shared.physics_client import PhysicsClient
from shared.physics_workers import PhysicsWorkers
from shared.settings import BusSettings, load
from shared.sim import Blowup
from shared.stats import wilson_interval
from shared.store_client import StoreClient, StoreError
from shared.tasks import cap_turning as cap_task
from shared.tasks import door_opening as door
from shared.trial_pool import (
    MethodItem,
    MethodsRun,
    NoWorkers,
    StaticWorkers,
    WorkerLost,
    WorkerSource,
    run_methods,
)

log = logging.getLogger("mm.evaluate")

HELP = "run seeded, randomised trials of every method through physics and report success rates"
#: where ``manifolds train --task door-opening`` stores the door manifold
DEFAULT_DOOR_MANIFOLD = door.TASK
#: how long to wait for (enough) workers before giving up [s]
DEFAULT_WAIT_S = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default=door.TASK, choices=[door.TASK, cap_task.TASK],
                        help="the task (door-opening)")  # fmt: skip
    parser.add_argument("--trials", type=int, default=100, help="trials per method (100)")
    parser.add_argument("--seed", type=int, default=1000, help="first env seed (1000)")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help=f"methods to run (default: all; door-opening: {', '.join(door_methods.METHODS)}; "
        f"cap-turning: {', '.join(cap.METHODS)})",
    )
    parser.add_argument(
        "--manifold",
        default=None,
        help=f"door-opening: store name of the door manifold, NAME or NAME:VERSION "
        f"({DEFAULT_DOOR_MANIFOLD}; manifold-human uses NAME-human); cap-turning: the stored "
        f"NAME-paper and NAME-structured ({evaluate_cap.DEFAULT_MANIFOLD})",
    )
    parser.add_argument(
        "--hand",
        dest="hands",
        nargs="+",
        metavar="HAND",
        help="physics hand ids to run the trials on (default: every lockstep physics service "
        "of the task on the bus, found by its liveliness token; docs/deploy.md; cap-turning: "
        "each with the controller serving the same hand)",
    )
    parser.add_argument(
        "--min-workers",
        type=int,
        default=1,
        help="wait for this many physics workers before the first trial (1)",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_WAIT_S,
        metavar="S",
        help=f"give up when no worker is there for this long [s] ({DEFAULT_WAIT_S:g})",
    )
    parser.add_argument("--plot", metavar="PNG", help="write success over door position "
                        "(cap-turning: over radius, offset, friction) here")  # fmt: skip
    parser.add_argument(
        "--trajectories",
        metavar="DIR",
        help="write the first success and first failure of each method as "
        "DIR/<method>-<success|failure>.npz (qpos per step, door position, seed) for replays",
    )
    parser.add_argument("--runner", default="bus", choices=["bus", "inprocess"],
                        help="bus: the physics (and, cap-turning, controller) services "
                        "(default); inprocess: the physics logic in this process (the same "
                        "trials; the manifolds still come from the store)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=1, metavar="N",
                        help="--runner inprocess: trials on N workers, each with its own "
                        "simulation (door-opening: threads; cap-turning: processes, its "
                        "controller being Python; the same outcomes; 1)")  # fmt: skip
    cap_opts = parser.add_argument_group("cap-turning")
    cap_opts.add_argument("--perturb", default="default", choices=list(cap_task.PERTURBATION_LEVELS),
                          help="perturbation level of the trials' scenes (default)")  # fmt: skip
    cap_opts.add_argument("--cycles", type=int, default=3, help="turning cycles per trial (3)")
    cap_opts.add_argument("--dataset", default=None, help="the demonstrations the manifolds were "
                          f"trained on: success threshold and ProMP ({evaluate_cap.DEFAULT_DATASET})")  # fmt: skip
    cap_opts.add_argument("--trials-file", default=None, metavar="JSON",
                          help=f"every trial, for re-analysis ({evaluate_cap.DEFAULT_TRIALS_FILE})")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print one JSON object only")


def _manifold(spec: str):
    name, _, version = spec.partition(":")
    with StoreClient() as store:
        manifold, v = store.load_manifold(name, int(version) if version else None)
    if manifold.task != door.TASK:
        raise ManifoldsError(f"manifold {name} v{v} is for {manifold.task}, not {door.TASK}")
    return manifold, v


def summarise(trials: list[door_methods.Trial]) -> dict[str, Any]:
    n = len(trials)
    k = sum(t.success for t in trials)
    lo, hi = wilson_interval(k, n)
    steps = [t.steps_to_success for t in trials if t.success]
    dapg_k = sum(t.steps_open > door_methods.DAPG_OPEN_STEPS for t in trials)
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "wilson95": [round(lo, 4), round(hi, 4)],
        "max_hinge_mean": float(np.mean([t.max_hinge for t in trials])),
        "steps_to_success_median": float(np.median(steps)) if steps else None,
        "dapg_successes": dapg_k,
        "per_trial": [t.summary() for t in trials],
    }


@dataclass
class DoorWorker:
    """One physics hand and this worker's own copy of the (stateful) policies."""

    hand: str
    physics: PhysicsClient | LocalTaskPhysics  # a bus worker's or an in-process one's
    policies: dict[str, door_methods.Policy]


@contextmanager
def door_worker(
    session: Any, hand: str, policies: dict[str, door_methods.Policy]
) -> Iterator[DoorWorker]:
    """The one place the evaluation opens a physics hand: it holds the hand's lockstep
    lease while it works (others get "hand busy"); a hand another client holds is not
    used (:class:`WorkerLost`: its trials go to the other workers)."""
    physics = PhysicsClient(session, hand)
    try:
        physics.acquire("evaluate", lockstep=True)
    except BusError as exc:
        raise WorkerLost(f"physics {hand}: {exc}") from exc
    try:
        yield DoorWorker(hand, physics, copy.deepcopy(policies))
    finally:
        physics.release()


def run_door_trial(worker: DoorWorker, item: MethodItem) -> door_methods.Trial:
    """One door trial on ``worker``; :class:`WorkerLost` if its physics went away."""
    try:
        return door_methods.run_trial(worker.physics, worker.policies[item.method], item.seed)
    except BusError as exc:
        try:  # still there: the error is the trial's own (e.g. a blow-up), not the worker's
            worker.physics.info(timeout_s=2.0)
        except BusError:
            raise WorkerLost(f"physics {worker.hand}: {exc}") from exc
        raise


def evaluate(
    session: Any,
    source: WorkerSource,
    policies: dict[str, door_methods.Policy],
    seeds: list[int],
    progress: Any = None,
    wait_s: float = 10.0,
    min_workers: int = 1,
) -> MethodsRun:
    """Every method's trials at ``seeds``, handed to whichever worker of ``source`` is free."""
    return run_methods(list(policies), seeds, source,
                       lambda hand: door_worker(session, hand, policies), run_door_trial,
                       progress, wait_s=wait_s, min_workers=min_workers)  # fmt: skip


def evaluate_inprocess(
    task: tasks.Task,
    builders: dict[str, Callable[[], door_methods.Policy]],
    seeds: list[int],
    progress: Any = None,
    workers: int = 1,
) -> MethodsRun:
    """The same trials as :func:`evaluate`, on ``workers`` in-process workers (threads of
    the same trial pool): each with the task's simulation of its own
    (:class:`shared.local_physics.LocalTaskPhysics`, what a lockstep physics worker does
    per request) and its own copy of the policies, as each physics worker on the bus
    (MuJoCo's step runs without the GIL). ``builders`` (:func:`door.policy_builders`)
    run one after another beside the trials, so the BC network's fit overlaps the other
    methods' trials."""
    with ThreadPoolExecutor(1, thread_name_prefix="door-policies") as building:
        built = {name: building.submit(build) for name, build in builders.items()}

        @contextmanager
        def local_worker(name: str) -> Iterator[DoorWorker]:
            yield DoorWorker(name, LocalTaskPhysics(task), {})

        def run_one(worker: DoorWorker, item: MethodItem) -> door_methods.Trial:
            if item.method not in worker.policies:  # its own copy (policies keep state)
                worker.policies[item.method] = copy.deepcopy(built[item.method].result())
            return door_methods.run_trial(worker.physics, worker.policies[item.method], item.seed)

        names = [f"inprocess{i}" for i in range(max(1, workers))]
        return run_methods(list(builders), seeds, StaticWorkers(names), local_worker, run_one,
                           progress)  # fmt: skip


class _Refused(Exception):
    """The run cannot start (a named hand of another task, no workers): exit code 2."""


def _evaluate_bus(args: argparse.Namespace, task: tasks.Task, policies, seeds, progress):
    with open_session(load(BusSettings)) as session:
        for hand in args.hands or []:  # named ones: a wrong one is an error, not skipped
            info = PhysicsClient(session, hand).info()
            if info.task.get("name") != task.name:
                raise _Refused(
                    f"physics {hand} runs {info.task.get('name')}, not {task.name} "
                    f"(start one: MM_PHYSICS_HAND={hand} MM_PHYSICS_TASK={task.name} "
                    "MM_PHYSICS_CLOCK=lockstep python -m services.physics)"
                )
        with PhysicsWorkers(session, task.name, args.hands) as source:
            try:
                return evaluate(session, source, policies, seeds, progress,
                                wait_s=args.wait, min_workers=args.min_workers)  # fmt: skip
            except NoWorkers as exc:
                refused = "; ".join(f"{h}: {why}" for h, why in source.refused.items())
                raise _Refused(
                    f"{exc}"
                    + (f" (not used: {refused})" if refused else "")
                    + f"\n(start one: MM_PHYSICS_HAND=rh0 MM_PHYSICS_TASK={task.name} "
                    "MM_PHYSICS_CLOCK=lockstep python -m services.physics)"
                ) from None


def save_trajectories(results: dict[str, list[door_methods.Trial]], out: str | Path) -> dict:
    """The first success and the first failure of each method, as npz files."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    saved: dict[str, dict[str, str]] = {}
    for name, trials in results.items():
        for outcome, want in (("success", True), ("failure", False)):
            trial = next((t for t in trials if t.success == want), None)
            if trial is None or trial.qpos is None:
                continue
            path = out / f"{name}-{outcome}.npz"
            np.savez(path, qpos=trial.qpos, door_pos=np.asarray(trial.door_pos),
                     seed=np.int64(trial.seed), max_hinge=np.float64(trial.max_hinge))  # fmt: skip
            saved.setdefault(name, {})[outcome] = str(path)
    return saved


def plot(results: dict[str, dict[str, Any]], path: str | Path) -> Path:
    from matplotlib.figure import Figure

    methods = list(results)
    fig = Figure(figsize=(3.2 * len(methods), 3.4))
    for i, name in enumerate(methods):
        ax = fig.add_subplot(1, len(methods), i + 1)
        rows = results[name]["per_trial"]
        pos = np.array([r["door_pos"] for r in rows])
        ok = np.array([r["success"] for r in rows])
        ax.scatter(pos[ok, 0], pos[ok, 2], c="tab:green", s=14, label="opened")
        ax.scatter(pos[~ok, 0], pos[~ok, 2], c="tab:red", marker="x", s=18, label="failed")
        r = results[name]
        ax.set_title(f"{name}\n{r['successes']}/{r['trials']}", fontsize=9)
        ax.set_xlabel("door x [m]")
        if i == 0:
            ax.set_ylabel("door z [m]")
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    return path


def run(args: argparse.Namespace) -> int:
    if args.trials < 1 or args.trials > 10_000:
        print("error: --trials must be within 1..10000", file=sys.stderr)
        return 2
    if not 1 <= args.min_workers <= 1000:
        print("error: --min-workers must be within 1..1000", file=sys.stderr)
        return 2
    if not 1 <= args.workers <= 64:
        print("error: --workers must be within 1..64", file=sys.stderr)
        return 2
    if args.workers != 1 and args.runner != "inprocess":
        print("error: --workers is for --runner inprocess (on the bus, every physics worker "
              "found takes trials)", file=sys.stderr)  # fmt: skip
        return 2
    if not 0 < args.wait <= 3600:
        print("error: --wait must be within 0..3600 s (above 0)", file=sys.stderr)
        return 2
    bad = [h for h in args.hands or [] if not re.match(keys.CHUNK_PATTERN, h)]
    if bad:
        print(f"error: --hand must match [A-Za-z0-9_.-]+, got {bad[0]!r}", file=sys.stderr)
        return 2
    if args.task == cap_task.TASK:
        return evaluate_cap.run(args)
    args.methods = args.methods or list(door_methods.METHODS)
    bad = [m for m in args.methods if m not in door_methods.METHODS]
    if bad:
        print(f"error: --methods: {', '.join(bad)} not a door-opening method "
              f"({', '.join(door_methods.METHODS)})", file=sys.stderr)  # fmt: skip
        return 2
    args.manifold = args.manifold or DEFAULT_DOOR_MANIFOLD
    task = tasks.get(args.task)
    demos = prepare(dapg.load(task.demonstrations / VENDORED_FILE))
    manifolds, versions = {}, {}
    name, _, pinned = args.manifold.partition(":")
    try:
        for method in args.methods:
            suffix = door_methods.MANIFOLD_SUFFIX.get(method)
            if suffix is None:
                continue
            spec = name + suffix + (f":{pinned}" if pinned and not suffix else "")
            manifolds[method], v = _manifold(spec)
            versions[method] = f"{name + suffix}:{v}"
    except StoreError as exc:
        print(
            f"error: {exc}\n(train it first: manifolds train --task {task.name})", file=sys.stderr
        )
        return 2
    except ManifoldsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.json:
        print(f"building the baselines from {len(demos)} demonstrations ...", file=sys.stderr)
    builders = door_methods.policy_builders(manifolds, demos, args.methods, seed=args.seed)
    seeds = list(range(args.seed, args.seed + args.trials))

    def progress(name: str, done: int, total: int) -> None:
        if not args.json and (done == total or done % 10 == 0):
            print(f"  {name}: {done}/{total} trials", file=sys.stderr, flush=True)

    try:
        if args.runner == "inprocess":
            evaluation = evaluate_inprocess(task, builders, seeds, progress, args.workers)
        else:
            policies = {m: build() for m, build in builders.items()}
            evaluation = _evaluate_bus(args, task, policies, seeds, progress)
    except _Refused as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (BusError, Blowup) as exc:  # a trial's own failure ends the run, one line
        print(f"error: {exc}", file=sys.stderr)
        return 1
    results = evaluation.results
    report = {
        "task": task.name,
        "seed": args.seed,
        "trials": args.trials,
        "success_rule": task.success_rule,
        "manifolds": versions,
        "workers": evaluation.workers,
        "methods": {name: summarise(trials) for name, trials in results.items()},
    }
    if args.plot:
        plot(report["methods"], args.plot)
    if args.trajectories:
        report["trajectories"] = save_trajectories(results, args.trajectories)
    if args.json:
        print(json.dumps(report))
        return 0
    kind = "in-process" if args.runner == "inprocess" else "physics"
    print(f"\n{task.name}: {args.trials} episodes per method, env seeds {seeds[0]}..{seeds[-1]}, "
          f"on {len(evaluation.workers)} {kind} workers "
          f"({', '.join(f'{h}: {n}' for h, n in evaluation.workers.items())} trials)")  # fmt: skip
    print(
        "| method | opened | rate | 95 % Wilson | max hinge [rad] | steps to open | DAPG rule (>25 steps open) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, r in report["methods"].items():
        lo, hi = r["wilson95"]
        med = r["steps_to_success_median"]
        print(
            f"| {name} | {r['successes']}/{r['trials']} | {r['success_rate']:.2f} | "
            f"{lo:.2f}-{hi:.2f} | {r['max_hinge_mean']:.2f} | "
            f"{'-' if med is None else f'{med:.0f}'} | {r['dapg_successes']}/{r['trials']} |"
        )
    return 0
