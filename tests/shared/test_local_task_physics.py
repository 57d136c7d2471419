"""The in-process task physics after a numerical blow-up: as the physics service, the
scene is reset and the request fails with a :class:`Blowup` naming it (the in-process
door evaluation prints it as one error line instead of a traceback)."""

from __future__ import annotations

import numpy as np
import pytest

from shared import tasks
from shared.local_physics import LocalTaskPhysics
from shared.messages.physics import DoorResetRequest
from shared.sim import Blowup


def test_a_blow_up_resets_the_scene_and_names_the_task() -> None:
    physics = LocalTaskPhysics(tasks.get("door-opening"))
    physics.reset(DoorResetRequest(seed=3))
    start = physics.step([], 0)[-1]
    physics.step([], 5)
    physics.sim.data.qvel[:] = 1e6  # a runaway state: what an unstable contact leaves
    with pytest.raises(Blowup, match="door-opening simulation blew up .*scene reset"):
        physics.step([], 5)
    again = physics.step([], 0)[-1]
    assert again.t == pytest.approx(start.t)
    np.testing.assert_array_equal(np.asarray(again.q), np.asarray(start.q))
    physics.step([], 5)  # and it steps on
