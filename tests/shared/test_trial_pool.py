"""shared.trial_pool without Zenoh: in-process workers (threads), seeded trials."""

from __future__ import annotations

import threading
from contextlib import contextmanager

import numpy as np
import pytest

from shared.trial_pool import MAX_ATTEMPTS, NoWorkers, StaticWorkers, WorkerLost, run_trials


def trial(seed: int) -> float:
    """A pure function of its seed, as every pool trial must be."""
    return float(np.random.default_rng(seed).normal(size=50).sum())


class Source(StaticWorkers):
    """Workers that can be added while a run lasts."""

    def __init__(self, names):
        super().__init__(names)
        self.changed = threading.Event()

    def add(self, name: str) -> None:
        self._names.add(name)
        self.changed.set()

    def wait_changed(self, timeout_s: float) -> bool:
        hit = self.changed.wait(timeout_s)
        self.changed.clear()
        return hit


@contextmanager
def opened(name: str, log: list[str]):
    log.append(f"open {name}")
    yield name
    log.append(f"close {name}")


def test_results_in_item_order_whatever_the_number_of_workers():
    seeds = list(range(40))
    runs = {}
    for n in (1, 3):
        log: list[str] = []
        by: dict[str, int] = {}

        def count(_i, _item, _result, worker, by=by):
            by[worker] = by.get(worker, 0) + 1

        runs[n] = run_trials(seeds, StaticWorkers([f"w{i}" for i in range(n)]),
                             lambda name, log=log: opened(name, log),
                             lambda _w, seed: trial(seed), progress=count)  # fmt: skip
        assert sum(by.values()) == len(seeds) and len(by) <= n
        assert sorted(log) == sorted([f"open w{i}" for i in range(n)]
                                     + [f"close w{i}" for i in range(n)])  # fmt: skip
    assert runs[1] == runs[3] == [trial(s) for s in seeds]


def test_a_lost_worker_gives_its_trial_back():
    lost_once = threading.Event()

    def run_one(worker: str, seed: int) -> tuple[float, str]:
        if worker == "flaky" and not lost_once.is_set():
            lost_once.set()
            raise WorkerLost("flaky went away")
        return trial(seed), worker

    log: list[str] = []
    results = run_trials(list(range(12)), StaticWorkers(["flaky", "steady"]),
                         lambda name: opened(name, log), run_one)  # fmt: skip
    assert [r for r, _ in results] == [trial(s) for s in range(12)]
    assert lost_once.is_set()
    assert {w for _, w in results} == {"steady"}  # the lost worker is not used again
    assert "close flaky" in log  # its connection was closed all the same


def test_a_worker_that_joins_late_is_put_to_work():
    source = Source(["first"])
    gate = threading.Event()
    seen: set[str] = set()

    def run_one(worker: str, seed: int) -> float:
        seen.add(worker)
        if worker == "first" and not gate.is_set():
            source.add("late")
            assert gate.wait(10), "the late worker never took a trial"
        if worker == "late":
            gate.set()
        return trial(seed)

    results = run_trials(list(range(6)), source, lambda name: opened(name, []), run_one)
    assert results == [trial(s) for s in range(6)]
    assert seen == {"first", "late"}


def test_the_trials_own_error_ends_the_run():
    def run_one(_worker: str, seed: int) -> float:
        if seed == 3:
            raise ValueError("seed 3 is broken")
        return trial(seed)

    with pytest.raises(ValueError, match="seed 3 is broken"):
        run_trials(list(range(8)), StaticWorkers(["a", "b"]),
                   lambda name: opened(name, []), run_one)  # fmt: skip


def test_no_workers_is_a_clear_error():
    with pytest.raises(NoWorkers, match="found 0 workers"):
        run_trials([1, 2], StaticWorkers([]), lambda name: opened(name, []),
                   lambda _w, s: s, wait_s=0.3)  # fmt: skip
    with pytest.raises(NoWorkers, match="fewer than 2"):
        run_trials([1, 2], StaticWorkers(["a"]), lambda name: opened(name, []),
                   lambda _w, s: s, wait_s=0.3, min_workers=2)  # fmt: skip


def test_a_trial_that_loses_every_worker_fails_the_run():
    def run_one(_worker: str, _seed: int) -> float:
        raise WorkerLost("gone")

    names = [f"w{i}" for i in range(MAX_ATTEMPTS)]
    with pytest.raises(NoWorkers, match=f"lost its worker {MAX_ATTEMPTS} times"):
        run_trials([0], StaticWorkers(names), lambda name: opened(name, []), run_one, wait_s=5)


def test_losing_the_last_worker_ends_the_run_after_the_wait():
    def run_one(_worker: str, seed: int) -> float:
        if seed == 2:
            raise WorkerLost("the only worker went away")
        return trial(seed)

    with pytest.raises(
        NoWorkers, match=r"no worker to run the trials on for 0.5 s \(\d+ of 5 left"
    ):
        run_trials(list(range(5)), StaticWorkers(["only"]), lambda name: opened(name, []),
                   run_one, wait_s=0.5)  # fmt: skip
