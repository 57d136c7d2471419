"""An in-process HandLink on the physics logic (no Zenoh, no service).

Each ``next_state`` advances the simulation by one state period, what the
physics service does per published state in its real-time loop, so a
:class:`~services.controller.runner.TurnRunner` on it runs the same
procedure as over the bus, only deterministic and as fast as MuJoCo steps.
Used by the controller's tests and by ``python -m services.controller.sweep``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from shared import scene as sc
from shared.sim import HandSim


class LocalHandLink:
    """``delay_states``: a command takes effect that many state periods after it is sent
    (what transport latency does to real-time physics running faster than real time:
    1 ms of wall time at 4x is 2 states of 2 ms)."""

    def __init__(
        self,
        cap_radius_cm: float | sc.SceneParams,
        steps_per_state: int = 2,
        seed: int = 0,
        delay_states: int = 0,
    ) -> None:
        params = (
            cap_radius_cm
            if isinstance(cap_radius_cm, sc.SceneParams)
            else sc.SceneParams(cap_radius_cm=cap_radius_cm, seed=seed)
        )  # a whole scene (perturbations included) or just a radius
        self.sim = HandSim(params)
        self.steps_per_state = steps_per_state
        self.sent = 0
        self.delay_states = delay_states
        self._pending: deque[tuple[int, np.ndarray]] = deque()
        self._states = 0

    def next_state(self, timeout_s: float):
        while self._pending and self._pending[0][0] <= self._states:
            self.sim.set_target(self._pending.popleft()[1])
        self.sim.step(self.steps_per_state)
        self._states += 1
        return self.sim.state()

    def send(self, q: np.ndarray) -> None:
        self.sent += 1
        if self.delay_states <= 0:
            self.sim.set_target(q)
        else:
            self._pending.append((self._states + self.delay_states, np.array(q, dtype=float)))

    def physics_alive(self) -> bool:
        return True
