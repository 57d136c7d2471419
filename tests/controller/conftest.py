"""A small real manifold for the controller tests: recorded through the physics logic
(in-process, lockstep) with the scripted demonstrator, built with the structured method."""

from __future__ import annotations

import numpy as np
import pytest

from services.datasource.recorder import record_dataset
from services.physics.sim import HandSim
from services.trainer.construction import build
from shared import scene as sc
from shared.manifold import Manifold


class LocalPhysics:
    """The recorder's Physics interface on HandSim (what the lockstep service does)."""

    def __init__(self) -> None:
        self.sim: HandSim | None = None

    def reset(self, cap_radius_cm: float, seed: int | None) -> dict:
        self.sim = HandSim(sc.SceneParams(cap_radius_cm=cap_radius_cm, seed=seed))
        return {}

    def step(self, targets: np.ndarray, n_steps: int):
        if len(targets) == 0:  # hold the last target (the step request's semantics)
            self.sim.step(n_steps)
            return [self.sim.state()]
        states = []
        for q in targets:
            self.sim.set_target(q)
            self.sim.step(n_steps)
            states.append(self.sim.state())
        return states


@pytest.fixture(scope="session")
def small_dataset():
    dataset, _ = record_dataset(LocalPhysics(), [1.5, 2.0, 2.5, 3.0, 3.5], sequences=3, seed=3)
    return dataset


@pytest.fixture(scope="session")
def structured_manifold(small_dataset) -> Manifold:
    return build(small_dataset, "structured").manifold
