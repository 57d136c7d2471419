"""An in-process HandLink on the physics logic (no Zenoh): for the runner's unit tests.

Each ``next_state`` advances the simulation by one state period, exactly
what the physics service does per published state in its realtime loop.
"""

from __future__ import annotations

import numpy as np

from services.physics.sim import HandSim
from shared import scene as sc


class SimLink:
    def __init__(self, cap_radius_cm: float, steps_per_state: int = 2, seed: int = 0) -> None:
        self.sim = HandSim(sc.SceneParams(cap_radius_cm=cap_radius_cm, seed=seed))
        self.steps_per_state = steps_per_state
        self.sent = 0
        self.alive = True
        self.stop_after_t: float | None = None  # simulate physics vanishing

    def next_state(self, timeout_s: float):
        if self.stop_after_t is not None and self.sim.time >= self.stop_after_t:
            self.alive = False
            return None
        self.sim.step(self.steps_per_state)
        return self.sim.state()

    def send(self, q: np.ndarray) -> None:
        self.sent += 1
        self.sim.set_target(q)

    def physics_alive(self) -> bool:
        return self.alive
