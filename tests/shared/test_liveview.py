"""The live view's pieces without a bus: states mirrored into each task's simulation, and
the scene a physics ``info`` describes rebuilt (cap radius, door position)."""

from __future__ import annotations

import numpy as np
import pytest

from shared import scene as sc
from shared.door_sim import DoorSim
from shared.liveview import mirror_sim
from shared.messages import HandState, PhysicsInfo
from shared.messages.physics import ClockStats, DoorState
from shared.sim import HandSim


def _info(sim, task: dict) -> PhysicsInfo:
    n = len(sim.state().q)
    return PhysicsInfo(
        hand="rh", task=task, joint_names=[f"j{i}" for i in range(n)],
        joint_ranges=[[-1.0, 1.0]] * n, actuated_joints=[], fingertips=[], timestep=0.002,
        control_steps=2, watchdog_s=0.5,
        clock=ClockStats.model_construct(), scene=sim.describe(), target=[0.0] * n,
        rejected_targets=0, blowups=0,
    )  # fmt: skip


def test_a_cap_state_is_shown_in_the_mirror():
    sim = HandSim(sc.SceneParams(cap_radius_cm=1.5))
    mirror = mirror_sim(_info(sim, {"name": "cap-turning"}))
    assert isinstance(mirror, HandSim) and mirror.params.cap_radius_cm == 1.5
    q = sc.open_posture()
    q[3] = 1.0  # FFJ2
    mirror.show(HandState(t=1.25, q=list(q), cap_angle=0.7))
    assert np.isclose(mirror.posture()[3], 1.0)
    assert np.isclose(mirror.data.qpos[mirror.scene.cap_qpos], 0.7)
    assert mirror.time == 1.25
    with pytest.raises(ValueError):
        mirror.show(HandState(t=1.5, q=[0.0] * 28))


def test_a_door_state_is_shown_in_the_mirror():
    sim = DoorSim()
    mirror = mirror_sim(_info(sim, {"name": "door-opening"}))
    assert isinstance(mirror, DoorSim)
    assert np.allclose(mirror.door_pos, sim.door_pos)
    q = np.zeros(28)
    q[10] = 0.8
    door = DoorState(hinge=0.4, latch=0.2, handle=[0.0, 0.0, 0.0], palm=[0.0, 0.0, 0.0])
    mirror.show(HandState(t=2.0, q=list(q), door=door))
    assert np.isclose(mirror.posture()[10], 0.8)
    assert np.isclose(mirror.door_state().hinge, 0.4)
    with pytest.raises(ValueError):
        mirror.show(HandState(t=2.0, q=[0.0] * 24))
