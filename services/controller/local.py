"""An in-process HandLink on the physics logic (no Zenoh, no service).

Each ``next_state`` advances the simulation by one state period, what the
physics service does per published state in its real-time loop, so a
:class:`~services.controller.runner.TurnRunner` on it runs the same
procedure as over the bus, only deterministic and as fast as MuJoCo steps.
Used by the controller's tests and by ``python -m services.controller.sweep``.
"""

from __future__ import annotations

import numpy as np

from services.physics.sim import HandSim
from shared import scene as sc


class LocalHandLink:
    def __init__(self, cap_radius_cm: float, steps_per_state: int = 2, seed: int = 0) -> None:
        self.sim = HandSim(sc.SceneParams(cap_radius_cm=cap_radius_cm, seed=seed))
        self.steps_per_state = steps_per_state
        self.sent = 0

    def next_state(self, timeout_s: float):
        self.sim.step(self.steps_per_state)
        return self.sim.state()

    def send(self, q: np.ndarray) -> None:
        self.sent += 1
        self.sim.set_target(q)

    def physics_alive(self) -> bool:
        return True
