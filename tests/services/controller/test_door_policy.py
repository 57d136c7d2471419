"""The door strategy's closed-loop time, on states made by hand (no physics)."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.door import ManifoldDoorPolicy, door_position
from shared import dapg
from shared.door_learning import VENDORED_FILE, build_manifold, prepare
from shared.messages.physics import DoorState, HandState
from shared.tasks import door_opening as door


@pytest.fixture(scope="module")
def manifold():
    return build_manifold(prepare(dapg.load(door.DEMONSTRATIONS_DIR / VENDORED_FILE)))


def _state(latch: float, hinge: float, pos=(-0.25, 0.3, 0.3)) -> HandState:
    handle = (np.asarray(pos) + door.HANDLE_OFFSET).tolist()
    return HandState(
        t=0.0, q=[0.0] * 28, door=DoorState(hinge=hinge, latch=latch, handle=handle, palm=handle)
    )


def test_time_waits_for_the_latch_and_the_hinge(manifold) -> None:
    policy = ManifoldDoorPolicy(manifold)
    start = _state(0.0, 0.0)
    np.testing.assert_allclose(door_position(start), [-0.25, 0.3, 0.3])
    assert policy.start(start, 200) is None  # closed loop
    for _ in range(150):  # the latch never turns: time stops just past its phase
        policy.target(_state(0.0, 0.0))
    assert policy.phase == pytest.approx(policy.latch_phase + policy.gate)
    for _ in range(150):  # latch turned, door not opening: stops past the hinge's phase
        policy.target(_state(0.5, 0.0))
    assert policy.phase == pytest.approx(policy.hinge_phase + policy.gate)
    before = policy.phase
    policy.target(_state(0.5, 0.5))  # opening: the pull runs at twice the pace
    assert policy.phase - before == pytest.approx(2.0 / 200)
    held = policy.phase
    policy.target(_state(0.5, 1.45))  # open: held
    assert policy.phase == held
    open_loop = ManifoldDoorPolicy(manifold, gated=False).start(start, 200)
    assert open_loop.shape == (200, 28)


def test_an_open_loop_plan_is_sent_whole_or_row_by_row() -> None:
    from services.controller.door import PlanPolicy

    plan = PlanPolicy(lambda pos, steps: np.tile(pos, (steps, 1)) + np.arange(steps)[:, None])
    start = _state(0.0, 0.0)
    targets = plan.start(start, 3)
    assert targets.shape == (3, 3)
    rows = [plan.target(start) for _ in range(4)]  # the same rows in order, then held
    np.testing.assert_array_equal(np.array(rows), np.vstack([targets, targets[-1:]]))
