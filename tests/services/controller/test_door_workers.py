"""Door trials on a pool of physics workers: a real router, real lockstep door physics
services (found on the bus, not listed), the evaluation's own trial runner in-process."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from services.controller import door as door_methods
from services.controller.evaluate import evaluate
from shared import dapg, tasks
from shared.door_learning import VENDORED_FILE, build_manifold, prepare
from shared.physics_workers import PhysicsWorkers
from shared.tasks import door_opening as door
from shared.trial_pool import NoWorkers
from tests.utils import REPO, Proc, python_module, service_env

pytestmark = pytest.mark.slow

HANDS = ("rh0", "rh1")
SEEDS = [11, 12, 13]
#: one closed-loop method (a step request per env step) and one open-loop plan
METHODS = ["manifold-human", "replay-nearest"]


def _door_physics(endpoint: str, hand: str) -> Proc:
    env = service_env(endpoint, MM_PHYSICS_HAND=hand, MM_PHYSICS_TASK=door.TASK,
                      MM_PHYSICS_CLOCK="lockstep", MM_BUS_INSTANCE=f"workers-{hand}")  # fmt: skip
    return python_module("services.physics", env=env)


@pytest.fixture(scope="module")
def workers(router_endpoint: str) -> Iterator[dict[str, Proc]]:
    cap_env = service_env(router_endpoint, MM_PHYSICS_HAND="workers-cap",
                          MM_PHYSICS_CLOCK="lockstep", MM_BUS_INSTANCE="workers-cap")  # fmt: skip
    procs = {hand: _door_physics(router_endpoint, hand) for hand in HANDS}
    procs["workers-cap"] = python_module("services.physics", env=cap_env)
    try:
        for proc in procs.values():
            proc.start()
        for proc in procs.values():
            proc.wait_for_line("physics ready", timeout=60)
        yield procs
    finally:
        for proc in procs.values():
            proc.stop()


@pytest.fixture(scope="module")
def policies() -> dict[str, door_methods.Policy]:
    demos = prepare(dapg.load(tasks.get(door.TASK).demonstrations / VENDORED_FILE))
    manifold = build_manifold(demos)
    return door_methods.policies({"manifold-human": manifold}, demos, METHODS)


def _outcomes(run) -> dict[str, list[dict]]:
    return {m: [t.summary() for t in trials] for m, trials in run.results.items()}


def test_per_trial_results_do_not_depend_on_the_number_of_workers(
    workers, policies, bus_session
) -> None:
    with PhysicsWorkers(bus_session, door.TASK, hands=["rh0"]) as one:
        single = evaluate(bus_session, one, policies, SEEDS)
    with PhysicsWorkers(bus_session, door.TASK) as found:
        pair = evaluate(bus_session, found, policies, SEEDS, min_workers=2)
        # the cap-turning physics on the same bus is seen and left out
        assert "runs cap-turning" in found.refused["workers-cap"]
    assert single.workers == {"rh0": len(METHODS) * len(SEEDS)}
    assert set(pair.workers) == set(HANDS) and sum(pair.workers.values()) == 6
    assert _outcomes(single) == _outcomes(pair)
    for method in METHODS:
        for a, b in zip(single.results[method], pair.results[method], strict=True):
            np.testing.assert_array_equal(a.qpos, b.qpos)  # every step, bit for bit
    assert [t.seed for t in pair.results["replay-nearest"]] == SEEDS


def _evaluate_cli(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "evaluate", "--methods", "replay-nearest",
         "--trials", "2", "--seed", "5", *args],
        env=service_env(endpoint), cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_the_command_finds_its_workers(workers, router_endpoint: str) -> None:
    res = _evaluate_cli(router_endpoint, "--min-workers", "2", "--json")
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads(res.stdout)
    assert set(report["workers"]) == set(HANDS) and sum(report["workers"].values()) == 2
    assert [t["seed"] for t in report["methods"]["replay-nearest"]["per_trial"]] == [5, 6]


@pytest.mark.parametrize(
    ("args", "error"),
    [
        (["--hand", "rh/0"], "--hand must match"),
        (["--min-workers", "0"], "--min-workers must be within 1..1000"),
        (["--wait", "-1"], "--wait must be within"),
    ],
)
def test_bad_options_name_themselves(args: list[str], error: str, capsys) -> None:
    from services.cli.main import main

    assert main(["evaluate", "--methods", "replay-nearest", *args]) == 2
    assert error in capsys.readouterr().err


def test_more_workers_than_there_are_is_a_clear_error(workers, policies, bus_session) -> None:
    with (
        PhysicsWorkers(bus_session, door.TASK) as found,
        pytest.raises(NoWorkers, match="found 2 workers within 1 s, fewer than 3"),
    ):
        evaluate(bus_session, found, policies, SEEDS, min_workers=3, wait_s=1.0)


def test_a_worker_that_stops_mid_run_loses_no_trial(workers, policies, bus_session) -> None:
    """rh1 is stopped after its first trial: its next one goes to rh0, same outcomes."""
    with PhysicsWorkers(bus_session, door.TASK, hands=["rh0"]) as one:
        reference = evaluate(bus_session, one, policies, SEEDS)

    def stop_rh1(method: str, done: int, _total: int) -> None:
        if workers["rh1"].alive() and done == 1:
            workers["rh1"].proc.send_signal(signal.SIGTERM)

    with PhysicsWorkers(bus_session, door.TASK, hands=list(HANDS)) as found:
        run = evaluate(bus_session, found, policies, SEEDS, progress=stop_rh1, min_workers=2)
    workers["rh1"].proc.wait(timeout=20)
    assert _outcomes(run) == _outcomes(reference)
    assert run.workers.get("rh0", 0) >= 1
