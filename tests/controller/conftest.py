"""A small real manifold for the controller tests: recorded through the physics logic
(in-process, lockstep) with the scripted demonstrator, built with the structured method."""

from __future__ import annotations

import pytest

from services.datasource.local import LocalPhysics
from services.datasource.recorder import record_dataset
from services.trainer.construction import build
from shared.manifold import Manifold


@pytest.fixture(scope="session")
def small_dataset():
    dataset, _ = record_dataset(LocalPhysics(), [1.5, 2.0, 2.5, 3.0, 3.5], sequences=3, seed=3)
    return dataset


@pytest.fixture(scope="session")
def structured_manifold(small_dataset) -> Manifold:
    return build(small_dataset, "structured").manifold
