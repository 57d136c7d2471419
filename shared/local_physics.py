"""The recorder's Physics interface on the physics logic in this process (no Zenoh).

What the lockstep physics service does per ``step`` request, so a recording
made with it is the same, byte for byte, as one through the bus
(``manifolds record`` with the same seed). Used by the benchmarks and the tests
that need a real recorded dataset without starting services.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from shared import scene as sc
from shared.messages import HandState, ResetRequest
from shared.sim import Blowup, HandSim, run_rows
from shared.tasks import Task


class LocalPhysics:
    def __init__(self) -> None:
        self.sim: HandSim | None = None

    def reset(self, request: ResetRequest) -> None:
        self.sim = HandSim(
            sc.SceneParams.from_request(request),
            None if request.q is None else np.asarray(request.q),
        )

    def step(
        self, targets: np.ndarray, n_steps: int, sample: np.ndarray | None = None
    ) -> list[HandState]:
        if self.sim is None:
            raise RuntimeError("reset() first")
        if len(targets) == 0:  # hold the last target (the step request's semantics)
            self.sim.step(n_steps)
            return [self.sim.state()] if sample is None or len(sample) else []
        return self.sim.run(np.asarray(targets), n_steps, sample)[1]


class LocalTaskPhysics:
    """A lockstep physics service's ``reset`` and ``step`` for a task simulation without a
    batch runner (the door, :class:`shared.door_sim.DoorSim`), in this process: per
    request what :class:`services.physics.core.PhysicsCore` does (one simulation, reset
    for each scene; each target set and held ``n_steps``; the states after the sampled
    targets). States are the simulation's own float64 values, as the binary step reply
    carries them, so a trial run here is the trial run through the bus."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.sim: Any = None

    def reset(self, request: Any) -> Any:
        if self.sim is None:
            self.sim = self.task.sim_class().from_request(request)
        else:
            self.sim.reset_to(request)
        return self.sim.describe()

    def step(
        self, targets: Any, n_steps: int, sample: Sequence[int] | None = None
    ) -> list[HandState]:
        if self.sim is None:
            raise RuntimeError("reset() first")
        rows = np.asarray(targets, dtype=np.float64)
        try:
            if not rows.size:  # hold the last target (the step request's semantics)
                self.sim.step(n_steps)
                return [self.sim.state()] if sample is None or len(sample) else []
            return run_rows(self.sim, rows.reshape(len(rows), -1), n_steps, sample)[1]
        except Blowup as exc:
            # as the physics service: the scene is reset and the request fails, naming why
            self.sim.reset_to(self.sim.request)
            raise Blowup(f"the {self.task.name} simulation blew up ({exc}); scene reset") from exc
