"""The recorder's Physics interface on the physics logic in this process (no Zenoh).

What the lockstep physics service does per ``step`` request, so a recording
made with it is the same, byte for byte, as one through the bus
(``manifolds record`` with the same seed). Used by the benchmarks and the tests
that need a real recorded dataset without starting services.
"""

from __future__ import annotations

import numpy as np

from shared import scene as sc
from shared.messages import HandState, ResetRequest
from shared.sim import HandSim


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
