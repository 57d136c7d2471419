"""`manifolds train --task door-opening` and `manifolds evaluate` end to end: a real router,
store (SQLite) and door physics (lockstep), the commands as subprocesses."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from shared.tasks import door_opening as door
from tests.utils import REPO, free_port, python_module, service_env

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def services(router_endpoint: str, tmp_path_factory) -> Iterator[dict[str, str]]:
    port = free_port()
    data = tmp_path_factory.mktemp("store")
    store_env = service_env(router_endpoint, MM_STORE_DATA_DIR=str(data), MM_STORE_PORT=str(port),
                     MM_STORE_BUS="false")  # fmt: skip
    physics_env = service_env(router_endpoint, MM_PHYSICS_HAND="door", MM_PHYSICS_TASK=door.TASK,
                       MM_PHYSICS_CLOCK="lockstep", MM_BUS_INSTANCE="door-eval")  # fmt: skip
    cap_env = service_env(router_endpoint, MM_PHYSICS_HAND="capeval", MM_PHYSICS_CLOCK="lockstep",
                   MM_BUS_INSTANCE="cap-eval")  # fmt: skip
    with (
        python_module("services.store", env=store_env) as store,
        python_module("services.physics", env=physics_env) as physics,
        python_module("services.physics", env=cap_env) as cap_physics,
    ):
        for proc, line in ((store, "store ready"), (physics, "physics ready"),
                           (cap_physics, "physics ready")):  # fmt: skip
            proc.wait_for_line(line, timeout=60)
        yield service_env(router_endpoint, MM_STORE_URL=f"http://127.0.0.1:{port}")
        assert physics.alive(), physics.output[-2000:]


def _manifolds(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        env=env, cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_a_missing_manifold_is_a_clear_error_not_a_retrain(services: dict[str, str]) -> None:
    res = _manifolds(services, "evaluate", "--trials", "1", "--manifold", "no-such-door")
    assert res.returncode == 2, res.stdout + res.stderr
    assert "no-such-door" in res.stderr and "manifolds train --task door-opening" in res.stderr


def test_train_then_evaluate_the_door(services: dict[str, str], tmp_path: Path) -> None:
    res = _manifolds(services, "train", "--task", door.TASK, "--no-eval", "--practice", "6",
                     "--json")  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    practised, human = json.loads(res.stdout)
    assert (practised["name"], human["name"]) == (door.TASK, f"{door.TASK}-human")
    assert practised["version"] == human["version"] == 1
    assert practised["parameters"] == list(door.DOOR_POS_NAMES)
    assert practised["metrics"]["practice_episodes"] == 6
    # the successful practice episodes are learned from beside the 25 people's
    extra = practised["metrics"]["practice_successes"]
    assert practised["n_samples"] == human["n_samples"] + 60 * extra

    plot = tmp_path / "door.png"
    res = _manifolds(services, "evaluate", "--trials", "2", "--seed", "3", "--methods",
                     "manifold", "manifold-human", "replay-nearest", "--json", "--plot",
                     str(plot))  # fmt: skip
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads(res.stdout)
    assert report["task"] == door.TASK and report["seed"] == 3
    assert report["manifolds"] == {"manifold": f"{door.TASK}:1",
                                   "manifold-human": f"{door.TASK}-human:1"}  # fmt: skip
    assert set(report["methods"]) == {"manifold", "manifold-human", "replay-nearest"}
    for r in report["methods"].values():
        assert r["trials"] == 2 and 0 <= r["successes"] <= 2
        assert r["success_rate"] == r["successes"] / 2
        lo, hi = r["wilson95"]
        assert 0.0 <= lo <= r["success_rate"] <= hi <= 1.0
        seeds = [t["seed"] for t in r["per_trial"]]
        assert seeds == [3, 4]
        for t in r["per_trial"]:
            assert (t["steps_to_success"] is not None) == t["success"]
            assert t["success"] == (t["max_hinge"] >= door.SUCCESS_HINGE_RAD)
    # the same seeds put the door in the same places for every method
    doors = [[t["door_pos"] for t in r["per_trial"]] for r in report["methods"].values()]
    assert doors[0] == doors[1] == doors[2]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # in process (the physics logic here, no bus), on one thread and on two: the same
    # trials, to the last bit
    for workers in ("1", "2"):
        res = _manifolds(services, "evaluate", "--trials", "2", "--seed", "3", "--methods",
                         "manifold", "manifold-human", "replay-nearest", "--json",
                         "--runner", "inprocess", "--workers", workers)  # fmt: skip
        assert res.returncode == 0, res.stdout + res.stderr
        local = json.loads(res.stdout)
        assert set(local["workers"]) <= {"inprocess0", "inprocess1"}
        assert sum(local["workers"].values()) == 6 and len(local["workers"]) <= int(workers)
        for name, r in report["methods"].items():
            assert local["methods"][name]["per_trial"] == r["per_trial"], (workers, name)


def test_workers_are_for_the_inprocess_runner(services: dict[str, str]) -> None:
    for extra in (["--workers", "2"], ["--workers", "2", "--task", "cap-turning"],
                  ["--workers", "0"], ["--workers", "65", "--runner", "inprocess"]):  # fmt: skip
        res = _manifolds(services, "evaluate", "--trials", "1", *extra)
        assert res.returncode == 2, res.stdout + res.stderr
        assert "--workers" in res.stderr


def test_physics_of_another_task_is_refused(services: dict[str, str]) -> None:
    res = _manifolds(services, "evaluate", "--trials", "1", "--methods", "replay-nearest",
                     "--hand", "capeval")  # fmt: skip
    assert res.returncode == 2
    assert "runs cap-turning, not door-opening" in res.stderr
