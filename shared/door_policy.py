"""The door manifold's strategy: time advanced closed loop on the door's events.

The strategy evaluates the door manifold at the door position (inferred from the handle
position physics reports) and advances its time coordinate: at the nominal pace while
reaching, held at the latch's phase until the latch has turned and at the hinge's phase
until the door has begun to open (the demonstrations' events, learned with the manifold),
then twice as fast through the pull (people pulled slowly; the episode has 200 steps),
and held once the door is open. The controller runs it over physics
(services/controller/door.py); the trainer's practice runs it in-process
(:func:`shared.door_learning.practice`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.manifold import Manifold
from shared.messages.physics import HandState
from shared.tasks import door_opening as door

GRID = 400  # phase resolution of the precomputed trajectory


def door_position(state: HandState) -> np.ndarray:
    """Where the door is, from where its handle is (the door closed)."""
    return np.asarray(state.door.handle) - door.HANDLE_OFFSET


@dataclass
class ManifoldDoorPolicy:
    """The door manifold with a closed-loop (or, ``gated=False``, an open-loop) time."""

    manifold: Manifold
    gated: bool = True
    reach_rate: float = 1.0  # phase per episode, until the latch turned
    turn_rate: float = 1.0  # until the door began to open
    pull_rate: float = 2.0  # afterwards
    gate: float = 0.02  # how far past an event's phase time may run ahead of it

    def __post_init__(self) -> None:
        self.latch_phase = float(self.manifold.extra["latch_phase"])
        self.hinge_phase = float(self.manifold.extra["hinge_phase"])

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        grid = np.linspace(0.0, 1.0, GRID + 1)
        self.trajectory = self.manifold.evaluate(grid, door_position(state))
        self.steps = steps
        self.phase = 0.0
        if not self.gated:
            idx = np.round(np.linspace(1.0 / steps, 1.0, steps) * GRID).astype(int)
            return self.trajectory[idx]
        return None

    def target(self, state: HandState) -> np.ndarray:
        d = state.door
        latched = d.latch < door.LATCH_TURNED_RAD
        closed = d.hinge < door.HINGE_OPENING_RAD
        rate = self.reach_rate if latched else self.turn_rate if closed else self.pull_rate
        phase = self.phase + rate / self.steps
        if latched:
            phase = min(phase, self.latch_phase + self.gate)
        elif closed:
            phase = min(phase, self.hinge_phase + self.gate)
        if d.hinge >= door.SUCCESS_HINGE_RAD + 0.05:
            phase = self.phase  # open: hold it there
        self.phase = min(phase, 1.0)
        return self.trajectory[int(round(self.phase * GRID))]


__all__ = ["GRID", "ManifoldDoorPolicy", "door_position"]
