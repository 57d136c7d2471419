"""``manifolds evaluate --task cap-turning``: seeded, randomised cap-turning trials.

Each trial draws a scene from its seed at the perturbation level (``--perturb``:
``shared.tasks.cap_turning.PERTURBATION_LEVELS``; the same scenes for every method), and
every method grasps and turns it (:mod:`services.controller.cap`). ``--runner bus`` (the
default) goes through the services: physics (``--hand``, lockstep clock), the store's
manifolds ``<manifold>-paper`` / ``<manifold>-structured`` and the controller service;
``--runner inprocess`` runs the same trials on the physics logic in this process (the
same manifolds from the store), for quick iteration. The demonstrations (``--dataset``)
give the success threshold and the ProMP baseline.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from services.controller import cap
from services.controller.closed_loop import ClosedLoopConfig
from shared.bus import BusError, open_session
from shared.dataset import Dataset, DatasetError
from shared.errors import ManifoldsError
from shared.physics_client import PhysicsClient
from shared.physics_workers import PhysicsWorkers
from shared.promp import ContextualProMP
from shared.settings import BusSettings, load
from shared.stats import wilson_interval
from shared.store_client import StoreClient, StoreError
from shared.tasks import cap_turning as task
from shared.trial_pool import (
    MethodItem,
    MethodsRun,
    NoWorkers,
    StaticWorkers,
    WorkerLost,
    run_methods,
)

log = logging.getLogger("mm.evaluate")

#: the stored manifolds are ``<name>-paper`` and ``<name>-structured``
#: (``manifolds train --method both`` stores them so)
DEFAULT_MANIFOLD = task.TASK
DEFAULT_DATASET = "data/demos.npz"
DEFAULT_HAND = "rh"
DEFAULT_TRIALS_FILE = "report/cap-trials.json"


def load_manifolds(name: str, methods: list[str]) -> tuple[dict[str, Any], dict[str, str]]:
    """The stored manifolds the methods need (construction -> Manifold), and their versions.
    A missing one is a StoreError (no silent retrain)."""
    out, versions = {}, {}
    with StoreClient() as store:
        for construction in sorted({cap.CONSTRUCTION[m] for m in methods if m in cap.CONSTRUCTION}):
            manifold, v = store.load_manifold(f"{name}-{construction}")
            if manifold.task != task.TASK:
                raise ManifoldsError(f"manifold {name}-{construction} v{v} is for {manifold.task}")
            out[construction], versions[construction] = manifold, f"{name}-{construction}:{v}"
    return out, versions


def _quantiles(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values)
    return {"median": float(np.median(a)), "p95": float(np.quantile(a, 0.95)),
            "max": float(a.max()), "mean": float(a.mean())}  # fmt: skip


def summarise(trials: list[cap.CapTrial]) -> dict[str, Any]:
    n = len(trials)
    k = sum(t.success for t in trials)
    lo, hi = wilson_interval(k, n)
    errors = [abs(t.radius_error_cm) for t in trials if t.radius_error_cm is not None]
    inside = [abs(t.radius_error_cm) for t in trials
              if t.radius_error_cm is not None and t.in_trained_range]  # fmt: skip
    within = sum(e <= cap.RADIUS_TOLERANCE_CM + 1e-9 for e in inside)
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "wilson95": [round(lo, 4), round(hi, 4)],
        "net_deg_per_cycle": _quantiles([t.deg_per_cycle for t in trials]),
        "max_backward_deg": _quantiles([t.max_backward_deg for t in trials]),
        "backward_over_limit": sum(t.max_backward_deg > cap.MAX_BACKWARD_DEG for t in trials),
        "ended_turned_back": sum(t.net_rotation_deg < 0 for t in trials),
        "radius_error_cm": _quantiles(errors),
        "radius_within_tolerance": [within, len(inside)],  # trials inside the trained range
        "regrasps_mean": float(np.mean([t.regrasps for t in trials])) if trials else 0.0,
        "failed_runs": sum(t.error is not None for t in trials),
    }


def _trial_runner(settings: cap.TrialSettings, promp):
    def run_one(backend, item: MethodItem) -> cap.CapTrial:
        return cap.run_trial(backend, item.seed, item.method, settings, promp)

    return run_one


def _bus_trial_runner(settings: cap.TrialSettings, promp):
    run_trial = _trial_runner(settings, promp)

    def run_one(backend: cap.Bus, item: MethodItem) -> cap.CapTrial:
        trial = run_trial(backend, item)
        if trial.error is not None and not backend.alive():  # the pair went, not the method
            raise WorkerLost(f"hand {backend.hand}: {trial.error}")  # its trial goes back
        return trial

    return run_one


def _run_pool(methods, seeds, source, open_worker, run_one, progress=None, **pool) -> MethodsRun:
    run = run_methods(methods, seeds, source, open_worker, run_one, progress, **pool)
    for method, trials in run.results.items():
        log.info("%s: %d/%d", method, sum(t.success for t in trials), len(trials))
    return run


# --- in-process workers: processes, since a trial is mostly Python (the GIL) -------------------
_CHILD: dict[str, Any] = {}


def _child_init(manifolds: dict[str, Any], settings: cap.TrialSettings, promp, closed) -> None:
    _CHILD.update(backend=cap.InProcess(manifolds, closed=closed), settings=settings,
                  promp=promp)  # fmt: skip


def _child_trial(method: str, seed: int) -> cap.CapTrial:
    return cap.run_trial(_CHILD["backend"], seed, method, _CHILD["settings"], _CHILD["promp"])


class _ChildWorker:
    """One worker process running trials on the physics logic (``cap.InProcess``)."""

    def __init__(self, manifolds: dict[str, Any], settings: cap.TrialSettings, promp,
                 closed: ClosedLoopConfig | None) -> None:  # fmt: skip
        self._pool = ProcessPoolExecutor(
            1, mp_context=multiprocessing.get_context("spawn"), initializer=_child_init,
            initargs=(manifolds, settings, promp, closed),
        )  # fmt: skip

    def trial(self, item: MethodItem) -> cap.CapTrial:
        return self._pool.submit(_child_trial, item.method, item.seed).result()

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


def evaluate_inprocess(
    manifolds: dict[str, Any],
    methods: list[str],
    seeds: list[int],
    settings: cap.TrialSettings,
    promp=None,
    progress=None,
    workers: int = 1,
    closed: ClosedLoopConfig | None = None,
) -> MethodsRun:
    """The trials on the physics logic: here (``workers`` 1) or on that many processes of
    their own, each taking the next trial when its last is done (the same outcomes);
    ``closed``: the closed loop's knobs (its defaults unless given)."""
    if workers <= 1:
        return _run_pool(methods, seeds, StaticWorkers(["inprocess0"]),
                         lambda _name: nullcontext(cap.InProcess(manifolds, closed=closed)),
                         _trial_runner(settings, promp), progress)  # fmt: skip

    @contextmanager
    def child(_name: str) -> Iterator[_ChildWorker]:
        worker = _ChildWorker(manifolds, settings, promp, closed)
        try:
            yield worker
        finally:
            worker.close()

    names = [f"inprocess{i}" for i in range(workers)]
    return _run_pool(methods, seeds, StaticWorkers(names), child,
                     lambda worker, item: worker.trial(item), progress)  # fmt: skip


# --- bus workers: physics + controller pairs, one per hand -------------------------------------
@contextmanager
def _bus_worker(
    session: Any, hand: str, manifold: str, wait_s: float, unpaired: dict[str, str]
) -> Iterator[cap.Bus]:
    """The pair of ``hand``: its (lockstep) physics, found by the pool, and the controller
    serving that hand; a physics without its controller is not used (:class:`WorkerLost`;
    why goes into ``unpaired``)."""
    backend = cap.Bus(session, hand, manifold)
    try:
        if not backend.controller_there(wait_s):
            unpaired[hand] = f"no controller serves hand {hand} within {wait_s:g} s"
            raise WorkerLost(unpaired[hand])
        yield backend
    finally:
        backend.close()


def evaluate_bus(
    session: Any,
    name: str,
    methods: list[str],
    seeds: list[int],
    settings: cap.TrialSettings,
    promp=None,
    progress=None,
    hands: list[str] | None = None,
    wait_s: float = 10.0,
    min_workers: int = 1,
) -> MethodsRun:
    """The trials on every physics + controller pair of the task the bus has (or the
    ``hands`` named), each pair taking the next trial when it is free. :class:`NoWorkers`
    (saying why and how to start a pair) if the run cannot start or no pair is left."""
    for hand in hands or []:  # named ones: a wrong one is an error, not skipped
        info = PhysicsClient(session, hand).info()
        if info.task.get("name") != task.TASK or info.clock.clock != "lockstep":
            raise NoWorkers(
                f"physics {hand} runs {info.task.get('name')} with the {info.clock.clock} "
                f"clock; start one: MM_PHYSICS_HAND={hand} MM_PHYSICS_CLOCK=lockstep "
                "python -m services.physics"
            )
    unpaired: dict[str, str] = {}
    with PhysicsWorkers(session, task.TASK, hands) as source:
        try:
            return _run_pool(
                methods, seeds, source,
                lambda hand: _bus_worker(session, hand, name, wait_s, unpaired),
                _bus_trial_runner(settings, promp), progress,
                wait_s=wait_s, min_workers=min_workers,
            )  # fmt: skip
        except NoWorkers as exc:
            refused = "; ".join(f"{h}: {why}" for h, why in {**source.refused, **unpaired}.items())
            raise NoWorkers(
                f"{exc}"
                + (f" (not used: {refused})" if refused else "")
                + f"\n(start a pair: MM_PHYSICS_HAND={DEFAULT_HAND} MM_PHYSICS_CLOCK=lockstep "
                f"python -m services.physics, and MM_CONTROLLER_HAND={DEFAULT_HAND} python "
                "-m services.controller)"
            ) from None


def plot(results: dict[str, list[cap.CapTrial]], path: str | Path) -> Path:
    """Success rate over cap radius, bottle offset and cap friction, per method."""
    from matplotlib.figure import Figure

    axes_of = {
        "cap radius [cm]": lambda t: t.scene["cap_radius_cm"],
        "bottle offset [mm]": lambda t: float(np.hypot(t.scene.get("bottle_x_mm", 0.0),
                                                       t.scene.get("bottle_y_mm", 0.0))),
        "cap friction [x]": lambda t: t.scene.get("cap_friction_scale", 1.0),
    }  # fmt: skip
    fig = Figure(figsize=(12, 3.6))
    for i, (label, get) in enumerate(axes_of.items()):
        ax = fig.add_subplot(1, 3, i + 1)
        for method, trials in results.items():
            x = np.array([get(t) for t in trials])
            ok = np.array([t.success for t in trials], dtype=float)
            if np.ptp(x) == 0:
                ax.plot([x[0]], [ok.mean()], "o", label=method)
                continue
            edges = np.linspace(x.min(), x.max() + 1e-9, 6)
            idx = np.digitize(x, edges) - 1
            centres = (edges[:-1] + edges[1:]) / 2
            rate = [ok[idx == b].mean() if (idx == b).any() else np.nan for b in range(5)]
            ax.plot(centres, rate, "o-", label=method)
        ax.set_xlabel(label)
        ax.set_ylim(-0.05, 1.05)
        if i == 0:
            ax.set_ylabel("success rate")
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def run(args: argparse.Namespace) -> int:
    methods = args.methods or list(cap.METHODS)
    bad = [m for m in methods if m not in cap.METHODS]
    if bad:
        print(f"error: --methods: {', '.join(bad)} not a cap-turning method "
              f"({', '.join(cap.METHODS)})", file=sys.stderr)  # fmt: skip
        return 2
    if args.cycles < 1 or args.cycles > 20:
        print("error: --cycles must be within 1..20", file=sys.stderr)
        return 2
    try:
        dataset = Dataset.load(args.dataset or DEFAULT_DATASET)
    except (OSError, DatasetError, ValueError) as exc:
        print(f"error: --dataset: cannot read {args.dataset or DEFAULT_DATASET}: {exc} "
              "(record one: manifolds record --seed 11 --out data/demos.npz)", file=sys.stderr)  # fmt: skip
        return 2
    name = args.manifold or DEFAULT_MANIFOLD
    try:
        manifolds, versions = load_manifolds(name, methods)
    except StoreError as exc:
        print(f"error: {exc}\n(train them first: manifolds train --dataset "
              f"{args.dataset or DEFAULT_DATASET} --method both --name {name})", file=sys.stderr)  # fmt: skip
        return 2
    except ManifoldsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    trained = (min(manifolds.values(), key=lambda m: m.radius_range[0]).radius_range
               if manifolds else (1.5, 3.5))  # fmt: skip
    settings = cap.TrialSettings(perturb=args.perturb, cycles=args.cycles,
                                 demonstrated=cap.demonstrated_degrees(dataset),
                                 trained_range=tuple(trained))  # fmt: skip
    promp = ContextualProMP().fit(dataset) if "promp-open" in methods else None
    seeds = list(range(args.seed, args.seed + args.trials))

    def progress(method: str, done: int, total: int) -> None:
        if not args.json and (done == total or done % 10 == 0):
            print(f"  {method}: {done}/{total} trials", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        if args.runner == "inprocess":
            run = evaluate_inprocess(manifolds, methods, seeds, settings, promp, progress,
                                     args.workers)  # fmt: skip
        else:
            with open_session(load(BusSettings)) as session:
                run = evaluate_bus(session, name, methods, seeds, settings, promp, progress,
                                   args.hands, args.wait, args.min_workers)  # fmt: skip
    except NoWorkers as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BusError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    results = run.results
    wall = time.perf_counter() - t0
    report = {
        "task": task.TASK,
        "seed": args.seed,
        "trials": args.trials,
        "perturb": args.perturb,
        "perturbation": task.PERTURBATION_LEVELS[args.perturb],
        "cycles": args.cycles,
        "runner": args.runner,
        "workers": run.workers,
        "success_rule": f"net rotation from the first contact >= {cap.DEGREES_FRACTION:.0%} of "
        f"{args.cycles} demonstrated cycles at the nearest trained radius, and no backward "
        f"motion over {cap.MAX_BACKWARD_DEG:g} deg",
        "demonstrated_deg": settings.demonstrated,
        "manifolds": versions,
        "wall_s": round(wall, 1),
        "trials_per_min": round(len(methods) * args.trials / wall * 60, 2),
        "methods": {m: summarise(trials) for m, trials in results.items()},
    }
    out = Path(args.trials_file or DEFAULT_TRIALS_FILE)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({**report, "per_trial": {m: [t.to_dict() for t in ts]
                                                      for m, ts in results.items()}}))  # fmt: skip
    report["trials_file"] = str(out)
    if args.plot:
        report["plot"] = str(plot(results, args.plot))
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"\n{task.TASK}: {args.trials} trials per method, seeds {seeds[0]}..{seeds[-1]}, "
          f"--perturb {args.perturb}, {args.cycles} cycles; {wall:.0f} s ({args.runner}, "
          f"{', '.join(f'{w}: {n}' for w, n in run.workers.items())} trials)")  # fmt: skip
    print(
        "| method | succeeded | rate | 95 % Wilson | net deg/cycle (median) | max backward "
        "[deg] (median / max) | radius within 0.2 cm (trained range) | regrasps (mean) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for m, r in report["methods"].items():
        lo, hi = r["wilson95"]
        w, n_in = r["radius_within_tolerance"]
        b = r["max_backward_deg"]
        print(f"| {m} | {r['successes']}/{r['trials']} | {r['success_rate']:.2f} | {lo:.2f}-{hi:.2f} "
              f"| {r['net_deg_per_cycle']['median']:.1f} | {b['median']:.1f} / {b['max']:.1f} "
              f"| {f'{w}/{n_in}' if n_in else '-'} | {r['regrasps_mean']:.2f} |")  # fmt: skip
    print(f"every trial: {out}")
    return 0
