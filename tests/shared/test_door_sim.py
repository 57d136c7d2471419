"""The door-opening simulation against gymnasium-robotics' own env (bit for bit)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from shared import tasks
from shared.door_sim import DoorSim, make_env, seeded_door_pos
from shared.errors import InputError
from shared.messages import RequestError
from shared.messages.physics import DoorResetRequest, HandState
from shared.tasks import door_opening as door


@pytest.fixture(scope="module")
def env():
    return make_env()


def test_the_task_is_the_models(env) -> None:
    m = env.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(28)]
    assert tuple(names) == door.JOINT_NAMES
    np.testing.assert_allclose(door.JOINT_RANGES, m.jnt_range[:28], atol=5e-4)
    assert m.nu == 28 and m.nq == 30
    assert float(m.opt.timestep) * door.FRAME_SKIP == pytest.approx(door.STEP_S)
    cameras = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)}
    assert set(door.SPEC.cameras) <= cameras
    assert tasks.get("door-opening") is door.SPEC
    assert door.SPEC.posture_dim == 28


@pytest.mark.parametrize("seed", [0, 1, 17])
def test_seeded_door_positions_are_the_envs(env, seed: int) -> None:
    env.reset(seed=seed)
    np.testing.assert_array_equal(env.model.body_pos[env.door_body_id], seeded_door_pos(seed))
    sim = DoorSim(DoorResetRequest(seed=seed))
    assert sim.describe().door_pos == seeded_door_pos(seed).tolist()


def test_stepping_is_the_envs_bit_for_bit(env) -> None:
    with np.load(door.DEMONSTRATIONS_DIR / "door-v0-human-demos.npz") as raw:
        actions = raw["actions"][:120]  # real actions, some beyond [-1, 1] (clipped)
    env.reset(seed=3)
    sim = DoorSim(DoorResetRequest(seed=3))
    for a in actions:
        env.step(a)
        sim.set_target(sim.target_from_action(a))
        sim.step(door.FRAME_SKIP)
    np.testing.assert_array_equal(env.data.qpos, sim.data.qpos)
    np.testing.assert_array_equal(env.data.qvel, sim.data.qvel)
    state = HandState.model_validate(sim.state().model_dump())  # a valid message
    assert len(state.q) == 28 and state.cap_angle is None
    assert state.door is not None
    assert state.progress("door.hinge") == pytest.approx(float(env.data.qpos[28]))
    assert state.door.latch == pytest.approx(float(env.data.qpos[29]))
    np.testing.assert_allclose(state.door.handle, env.data.site_xpos[env.handle_site_id])


def test_reset_places_door_and_posture() -> None:
    q = np.zeros(28)
    q[0] = 0.1
    sim = DoorSim(DoorResetRequest(door_pos=[-0.25, 0.3, 0.3], q=q.tolist()))
    assert sim.describe().door_pos == [-0.25, 0.3, 0.3]
    assert sim.state().q[0] == pytest.approx(0.1)
    assert sim.time == 0.0
    sim.step(10)
    sim.reset_to(DoorResetRequest())  # the middle of the env's box, time back to 0
    assert sim.time == 0.0
    np.testing.assert_allclose(sim.describe().door_pos, door.DRAW_BOX.mean(axis=1))


def test_bad_resets_and_targets_name_the_problem() -> None:
    with pytest.raises(RequestError, match="door_z must be within") as err:
        DoorResetRequest.parse(b'{"door_pos": [-0.25, 0.3, 0.9]}')
    assert err.value.field == "door_pos"
    sim = DoorSim()
    with pytest.raises(ValueError, match=r"shape \(28,\)"):
        sim.set_target(np.zeros(24))
    with pytest.raises(ValueError, match="ARTz"):
        sim.set_target(np.full(28, 9.0))
    with pytest.raises(InputError):
        tasks.get("door-closing")
