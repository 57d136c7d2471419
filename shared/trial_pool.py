"""Trials handed out to whichever worker is free (no Zenoh here: see ``shared.physics_workers``).

An evaluation is a list of trials, each a pure function of its item (seed, method and the
run's settings), so where and in which order they run does not change any outcome; the
results come back in the items' order. A worker is whatever :class:`WorkerSource` finds
(a physics + controller pair on some machine, named by its hand id); each gets one thread
here that takes the next item from a queue when its last one is done, so fast and slow
workers share the load. Workers may come and go while the run lasts: a worker that
appears is put to work, and one that is lost (``run_one`` raised :class:`WorkerLost`)
gives its trial back to the queue for another worker.

To plug a task in, give :func:`run_trials`:

* ``open_worker(name)``: a context manager around one worker's connection (e.g. a
  :class:`~shared.physics_client.PhysicsClient` and the worker's own copy of stateful
  policies), entered in that worker's thread and left when it is done;
* ``run_one(worker, item)``: one trial on it, raising :class:`WorkerLost` when the worker
  is gone (any other exception is the trial's own and ends the run with it).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from shared.errors import ManifoldsError

log = logging.getLogger("mm.trial_pool")

Item = TypeVar("Item")
Result = TypeVar("Result")
Worker = TypeVar("Worker")

#: a trial given back this often (its workers lost each time) fails the run
MAX_ATTEMPTS = 3


class WorkerLost(ManifoldsError):
    """The worker went away during a trial: the trial is run again on another one."""


class NoWorkers(ManifoldsError):
    """No worker (left) to run the trials on."""


class WorkerSource(Protocol):
    def workers(self) -> set[str]:
        """The names of the workers there are now."""

    def wait_changed(self, timeout_s: float) -> bool:
        """Block until the set of workers may have changed (True) or ``timeout_s`` passed."""


class StaticWorkers:
    """A fixed set of workers (e.g. in-process ones, or for tests)."""

    def __init__(self, names: Sequence[str]):
        self._names = set(names)

    def workers(self) -> set[str]:
        return set(self._names)

    def wait_changed(self, timeout_s: float) -> bool:
        time.sleep(min(timeout_s, 0.05))
        return False


def run_trials(
    items: Sequence[Item],
    source: WorkerSource,
    open_worker: Callable[[str], AbstractContextManager[Worker]],
    run_one: Callable[[Worker, Item], Result],
    *,
    progress: Callable[[int, Item, Result, str], None] | None = None,
    wait_s: float = 10.0,
    min_workers: int = 1,
    max_workers: int | None = None,
) -> list[Result]:
    """Every item's result, in the items' order, run on the workers ``source`` finds.

    ``progress(index, item, result, worker)`` is called (from a worker's thread, one call
    at a time) as each trial ends. :class:`NoWorkers` if no worker is there for
    ``wait_s`` while trials are left, or fewer than ``min_workers`` at the start;
    ``max_workers`` caps how many are used at once.
    """
    pending: queue.SimpleQueue[tuple[int, int]] = queue.SimpleQueue()  # (index, attempt)
    for i in range(len(items)):
        pending.put((i, 1))
    results: dict[int, Result] = {}
    lock = threading.Lock()
    done = threading.Event()
    failure: list[BaseException] = []
    active: dict[str, threading.Thread] = {}
    lost: set[str] = set()  # workers that failed: not used again in this run

    def finish_if_done() -> None:
        if len(results) == len(items) or failure:
            done.set()

    def work(name: str) -> None:
        try:
            with open_worker(name) as worker:
                while not done.is_set():
                    try:
                        index, attempt = pending.get(timeout=0.1)
                    except queue.Empty:
                        continue
                    try:
                        result = run_one(worker, items[index])
                    except WorkerLost as exc:
                        if attempt >= MAX_ATTEMPTS:
                            raise NoWorkers(
                                f"trial {index} lost its worker {attempt} times; last: {exc}"
                            ) from exc
                        log.warning("worker %s lost (%s): trial %d goes back", name, exc, index)
                        pending.put((index, attempt + 1))
                        with lock:
                            lost.add(name)
                        return
                    with lock:
                        results[index] = result
                        if progress is not None:
                            progress(index, items[index], result, name)
                        finish_if_done()
        except WorkerLost as exc:  # lost while opening or closing: its trials are queued
            log.warning("worker %s lost: %s", name, exc)
            with lock:
                lost.add(name)
        except BaseException as exc:  # noqa: BLE001 - the trial's own error ends the run
            with lock:
                failure.append(exc)
                done.set()
        finally:
            with lock:
                active.pop(name, None)

    if not items:
        return []
    deadline = time.monotonic() + wait_s
    while len(source.workers()) < min_workers:
        if time.monotonic() > deadline:
            raise NoWorkers(
                f"found {len(source.workers())} workers within {wait_s:g} s, "
                f"fewer than {min_workers}"
            )
        source.wait_changed(0.2)
    idle_since = time.monotonic()
    try:
        while not done.is_set():
            there = source.workers()  # may ask the bus: not under the lock the workers need
            with lock:
                names = sorted(there - lost - set(active))
                room = None if max_workers is None else max_workers - len(active)
                for name in names[:room]:
                    log.info("worker %s joins", name)
                    thread = threading.Thread(target=work, args=(name,), name=f"trial-{name}")
                    active[name] = thread
                    thread.start()
                busy = bool(active)
            if busy:
                idle_since = time.monotonic()
            elif time.monotonic() - idle_since > wait_s:
                raise NoWorkers(
                    f"no worker to run the trials on for {wait_s:g} s "
                    f"({len(items) - len(results)} of {len(items)} left)"
                )
            source.wait_changed(0.2)
    finally:
        done.set()  # stops the workers when the caller's thread is interrupted too
        with lock:
            threads = list(active.values())
        for thread in threads:
            thread.join()
    if failure:
        raise failure[0]
    return [results[i] for i in range(len(items))]


@dataclass(frozen=True)
class MethodItem:
    """One trial of an evaluation: its outcome depends on these (and the run's settings)."""

    method: str
    seed: int


@dataclass
class MethodsRun:
    results: dict[str, list[Any]]  # method -> its trials, in the seeds' order
    workers: dict[str, int] = field(default_factory=dict)  # trials run per worker


def run_methods(
    methods: Sequence[str],
    seeds: Sequence[int],
    source: WorkerSource,
    open_worker: Callable[[str], AbstractContextManager[Worker]],
    run_one: Callable[[Worker, MethodItem], Result],
    progress: Callable[[str, int, int], None] | None = None,
    **pool: Any,
) -> MethodsRun:
    """Every method's trial at every seed through :func:`run_trials`, grouped by method;
    ``progress(method, done, of)`` as each ends; ``pool``: :func:`run_trials`' options."""
    items = [MethodItem(m, seed) for m in methods for seed in seeds]
    done = dict.fromkeys(methods, 0)
    workers: dict[str, int] = {}

    def on_trial(_index: int, item: MethodItem, _result: Any, name: str) -> None:
        done[item.method] += 1
        workers[name] = workers.get(name, 0) + 1
        if progress is not None:
            progress(item.method, done[item.method], len(seeds))

    t0 = time.perf_counter()
    trials = run_trials(items, source, open_worker, run_one, progress=on_trial, **pool)
    results: dict[str, list[Any]] = {m: [] for m in methods}
    for item, trial in zip(items, trials, strict=True):
        results[item.method].append(trial)
    log.info("%d trials in %.1f s on %s", len(items), time.perf_counter() - t0, workers)
    return MethodsRun(results, dict(sorted(workers.items())))


__all__ = [
    "MAX_ATTEMPTS",
    "MethodItem",
    "MethodsRun",
    "NoWorkers",
    "StaticWorkers",
    "WorkerLost",
    "WorkerSource",
    "run_methods",
    "run_trials",
]
