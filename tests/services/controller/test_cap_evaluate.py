"""``manifolds evaluate --task cap-turning``: the bus runner (real router, store, lockstep
physics and controller services) against the in-process runner on the same seeds, and the
perturbations physics takes at reset."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.controller import cap
from shared import scene as sc
from shared.messages import RequestError, ResetRequest
from shared.sim import HandSim
from shared.store_client import StoreClient
from shared.tasks.cap_turning import PERTURBATION_LEVELS, SceneError, draw_perturbation
from tests.utils import REPO, free_port, python_module, service_env

HAND = "capeval"
HAND2 = "capeval2"  # a second physics + controller pair
LONE = "capeval-lone"  # a physics without a controller


# --- perturbations ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "field,value",
    [("bottle_x_mm", 6.0), ("bottle_y_mm", -5.5), ("cap_friction_scale", 0.4),
     ("resistance_scale", 3.5), ("joint_noise_deg", -1.0), ("latency_ms", 1e4)],
)  # fmt: skip
def test_a_bad_perturbation_names_its_field(field: str, value: float) -> None:
    with pytest.raises(RequestError, match=field):
        ResetRequest.parse(json.dumps({field: value}).encode())
    with pytest.raises(SceneError, match=field) as exc:
        sc.SceneParams(**{field: value})
    assert exc.value.field == field


def test_perturbations_are_seeded_and_in_range() -> None:
    for level, ranges in PERTURBATION_LEVELS.items():
        scene = draw_perturbation(7, level)
        assert scene == draw_perturbation(7, level) and scene["seed"] == 7
        for name, (lo, hi) in ranges.items():
            assert lo <= scene[name] <= hi
    assert draw_perturbation(7, "hard") != draw_perturbation(8, "hard")
    with pytest.raises(SceneError, match="perturb"):
        draw_perturbation(1, "extreme")


def test_the_scene_carries_the_perturbations() -> None:
    sim = HandSim(sc.SceneParams(bottle_x_mm=4.0, bottle_y_mm=-2.0, cap_friction_scale=1.5,
                                 resistance_scale=2.0, seed=1))  # fmt: skip
    body = sim.model.body("bottle")
    assert np.allclose(sim.model.body_pos[body.id][:2], [0.004, -0.002])
    cap_joint = sim.model.joint(sc.CAP_JOINT)
    assert sim.model.dof_frictionloss[cap_joint.dofadr[0]] == pytest.approx(0.02)
    assert sim.model.dof_damping[cap_joint.dofadr[0]] == pytest.approx(0.004)
    assert sim.model.geom_friction[sim.scene.cap_geom][0] == pytest.approx(1.5)
    desc = sim.describe()
    assert (desc.bottle_x_mm, desc.resistance_scale) == (4.0, 2.0)
    assert desc.cap_centre[:2] == pytest.approx([0.004, -0.002])


def test_latency_delays_a_target_and_noise_disturbs_only_the_report() -> None:
    sim = HandSim(sc.SceneParams(latency_ms=20.0, joint_noise_deg=1.0, seed=3))
    before = sim.data.ctrl.copy()
    q = sim.posture() + 0.3
    sim.set_target(q)
    sim.step(5)  # 10 ms: not yet
    assert np.array_equal(sim.data.ctrl, before)
    sim.step(6)  # 22 ms: in force
    assert not np.array_equal(sim.data.ctrl, before)
    noise = np.degrees(np.asarray(sim.state().q) - sim.posture())
    assert 0.3 < noise.std() < 2.0  # sigma 1 deg over 24 joints


# --- the command, bus and in-process ------------------------------------------------------------
@pytest.fixture(scope="module")
def services(router_endpoint: str, default_dataset, structured_manifold,
             tmp_path_factory) -> Iterator[dict]:  # fmt: skip
    from shared.construction import build

    data = tmp_path_factory.mktemp("cap-eval")
    port = free_port()
    env = service_env(router_endpoint, MM_STORE_DATA_DIR=str(data), MM_STORE_PORT=str(port),
                      MM_STORE_BUS="false", MM_STORE_URL=f"http://127.0.0.1:{port}")  # fmt: skip

    def physics_env(hand: str) -> dict[str, str]:
        return {**env, "MM_PHYSICS_HAND": hand, "MM_PHYSICS_CLOCK": "lockstep",
                "MM_BUS_INSTANCE": f"{hand}-physics"}  # fmt: skip

    def controller_env(hand: str) -> dict[str, str]:
        return {**env, "MM_CONTROLLER_HAND": hand, "MM_BUS_INSTANCE": f"{hand}-ctl"}

    dataset = default_dataset.save(data / "demos.npz")
    with (
        python_module("services.store", env=env) as store,
        python_module("services.physics", env=physics_env(HAND)) as physics,
        python_module("services.controller", env=controller_env(HAND)) as controller,
        python_module("services.physics", env=physics_env(HAND2)) as physics2,
        python_module("services.controller", env=controller_env(HAND2)) as controller2,
        python_module("services.physics", env=physics_env(LONE)) as lone,
    ):
        store.wait_for_line("store ready", timeout=60)
        with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:
            client.upload("cap-turning-structured", structured_manifold.to_dict(),
                          method="structured")  # fmt: skip
            paper = build(default_dataset, "paper").manifold
            client.upload("cap-turning-paper", paper.to_dict(), method="paper")
        for proc in (physics, physics2, lone):
            proc.wait_for_line("physics ready", timeout=60)
        for proc in (controller, controller2):
            proc.wait_for_line("ready", timeout=60)
        yield {"env": env, "dataset": str(dataset), "dir": data}


def _evaluate(services: dict, *args: str, hands: tuple[str, ...] = (HAND,)):
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "evaluate", "--task", "cap-turning", "--hand",
         *hands, "--dataset", services["dataset"], *args],
        env=services["env"], cwd=REPO, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_a_missing_manifold_is_a_clear_error(services: dict) -> None:
    res = _evaluate(services, "--trials", "1", "--manifold", "no-such-cap")
    assert res.returncode == 2, res.stdout + res.stderr
    assert "no-such-cap-paper" in res.stderr and "manifolds train" in res.stderr


def _per_trial(path: Path) -> dict[str, list[dict]]:
    """Every trial of a trials file, without its wall time (the one thing a worker changes)."""
    per = json.loads(path.read_text())["per_trial"]
    return {m: [{k: v for k, v in t.items() if k != "wall_s"} for t in ts] for m, ts in per.items()}


def test_trials_do_not_depend_on_the_runner_or_the_workers(services: dict, tmp_path: Path) -> None:
    """One seeded trial of every method on one in-process worker, on two worker processes,
    and through two lockstep physics + controller pairs on the bus: the same trials, each
    pair taking some. (One test, three runs: each run of the command costs seconds.)"""
    runs = {
        "inprocess-1": ("--runner", "inprocess"),
        "inprocess-2": ("--runner", "inprocess", "--workers", "2"),
        "bus-2": ("--runner", "bus", "--min-workers", "2"),
    }
    per_trial, workers = {}, {}
    for label, runner in runs.items():
        out, plot = tmp_path / f"{label}.json", tmp_path / f"{label}.png"
        res = _evaluate(services, "--trials", "1", "--seed", "4", "--json", *runner,
                        "--trials-file", str(out), "--plot", str(plot),
                        hands=(HAND, HAND2))  # fmt: skip
        assert res.returncode == 0, res.stdout + res.stderr
        report = json.loads(res.stdout)
        assert report["task"] == "cap-turning" and report["seed"] == 4
        assert set(report["methods"]) == set(cap.METHODS)
        for r in report["methods"].values():
            assert r["trials"] == 1 and r["success_rate"] == r["successes"]
            assert r["wilson95"][0] <= r["success_rate"] <= r["wilson95"][1]
        assert plot.stat().st_size > 0
        workers[label] = report["workers"]
        per_trial[label] = _per_trial(out)
    assert workers["inprocess-1"] == {"inprocess0": len(cap.METHODS)}
    assert set(workers["inprocess-2"]) == {"inprocess0", "inprocess1"}
    assert set(workers["bus-2"]) == {HAND, HAND2}
    for label in runs:
        assert sum(workers[label].values()) == len(cap.METHODS)
    local = per_trial["inprocess-1"]
    assert per_trial["inprocess-2"] == local  # bit for bit: the same logic in another process
    for method in cap.METHODS:
        (bus,), (here,) = per_trial["bus-2"][method], local[method]
        assert bus["scene"] == here["scene"] == draw_perturbation(4, "default")
        assert bus["error"] is None and here["error"] is None
        assert bus["net_rotation_deg"] == pytest.approx(here["net_rotation_deg"], abs=1e-6)
        assert bus["max_backward_deg"] == pytest.approx(here["max_backward_deg"], abs=1e-6)
        assert bus["estimated_radius_cm"] == here["estimated_radius_cm"]
        assert bus["success"] == here["success"]


def test_a_physics_without_its_controller_is_not_used(services: dict) -> None:
    res = _evaluate(services, "--trials", "1", "--methods", "paper", "--wait", "3",
                    hands=(LONE,))  # fmt: skip
    assert res.returncode == 2, res.stdout + res.stderr
    last = res.stderr.strip().splitlines()[-2:]  # the error, and how to start a pair
    assert f"no controller serves hand {LONE}" in last[0], res.stderr
    assert "MM_CONTROLLER_HAND" in last[1]


def test_bad_workers_are_refused(services: dict) -> None:
    res = _evaluate(services, "--trials", "1", "--runner", "bus", "--workers", "2")
    assert res.returncode == 2 and "--workers is for --runner inprocess" in res.stderr
