"""The physics service runs the door-opening task from its task definition alone."""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh

from services.physics.core import PhysicsCore
from services.physics.settings import PhysicsSettings
from shared import bus, keys
from shared.errors import InputError
from shared.messages import PhysicsInfo, RequestError, StepReply, encode_joints
from shared.messages.physics import DoorScene
from shared.settings import BusSettings
from shared.tasks import door_opening as door
from tests.services.physics.test_service import _start
from tests.utils import Proc


def _door_core(**settings: object) -> PhysicsCore:
    return PhysicsCore(PhysicsSettings(clock="lockstep", task=door.TASK, **settings))


def test_info_says_which_task_and_dimension() -> None:
    info = PhysicsInfo.decode(_door_core().handle_info())
    assert info.task["name"] == door.TASK and info.task["posture_dim"] == 28
    assert info.joint_names == list(door.JOINT_NAMES)
    assert [p["name"] for p in info.task["parameters"]] == list(door.DOOR_POS_NAMES)
    assert len(info.target) == 28 and isinstance(info.scene, DoorScene)
    assert info.clock.state_rate_hz == pytest.approx(100.0)  # one env step per state
    assert info.control_steps == door.FRAME_SKIP


def test_reset_step_and_targets_have_the_tasks_dimension() -> None:
    core = _door_core()
    scene = DoorScene.decode(core.handle_reset(json.dumps({"seed": 5}).encode()))
    assert scene.seed == 5
    q = np.zeros(28)
    q[0] = -0.2  # arm forward
    reply = StepReply.decode(
        core.handle_step(json.dumps({"targets": [q.tolist()] * 3, "n_steps": 5}).encode())
    )
    assert len(reply.states) == 3
    assert reply.states[-1].q[0] < reply.states[0].q[0] < 0  # moving towards the target
    assert reply.states[-1].door is not None
    with pytest.raises(RequestError, match=r"shape \(28,\)") as err:
        core.handle_step(json.dumps({"targets": [[0.0] * 24]}).encode())
    assert err.value.field == "targets.0"
    assert not core.on_target(encode_joints(np.zeros(24)))  # a cap-turning vector: refused
    assert core.on_target(encode_joints(q, 28))
    with pytest.raises(RequestError) as err:
        core.handle_reset(b'{"cap_radius_cm": 2.0}')  # another task's reset
    assert err.value.field == "cap_radius_cm"


def test_a_bad_initial_scene_or_task_fails_clearly() -> None:
    with pytest.raises(InputError, match="MM_PHYSICS_INITIAL_RESET"):
        _door_core(initial_reset='{"door_pos": [0, 0, 9]}')
    with pytest.raises(ValueError, match="unknown task 'door-closing'"):
        PhysicsSettings(task="door-closing")


@pytest.fixture(scope="module")
def door_physics(router_endpoint: str) -> Iterator[Proc]:
    yield from _start(
        router_endpoint, "door", "door", MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_TASK=door.TASK
    )


def test_the_service_serves_the_door_over_the_bus(door_physics: Proc, router_endpoint: str) -> None:
    with bus.open_session(BusSettings(connect=[router_endpoint])) as session:
        info = PhysicsInfo.decode(bus.query(session, keys.physics_info("door")))
        assert info.task["name"] == door.TASK
        bus.query(session, keys.physics_reset("door"), b'{"seed": 1}')
        sub = session.declare_subscriber(keys.hand_state("door"), zenoh.handlers.FifoChannel(8))
        raw = bus.query(session, keys.physics_step("door"), b'{"n_steps": 5}')
        assert StepReply.decode(raw).states[0].door is not None
        sample = sub.recv()  # lockstep publishes the state after each request
        assert b'"door"' in sample.payload.to_bytes()
        png = bus.query(session, keys.physics_render("door"), b'{"width": 64, "height": 48}')
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        with pytest.raises(bus.BusError, match="camera"):
            bus.query(session, keys.physics_render("door"), b'{"camera": "closeup"}')
