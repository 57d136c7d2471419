"""Small seeded synthetic datasets for the trainer tests."""

from __future__ import annotations

import pytest

from shared.synthetic import make_dataset
from shared.ukr import limit_blas_threads


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    # Many small L-BFGS problems: a single BLAS thread is much faster on a busy machine.
    with limit_blas_threads(1):
        yield


@pytest.fixture(scope="session")
def small_dataset():
    """4 radii x 2 sequences of 30-36 postures (two inner radii for leave-one-radius-out)."""
    return make_dataset((1.5, 2.0, 2.5, 3.0), sequences_per_radius=2, seed=3, n_range=(30, 36))


@pytest.fixture(scope="session")
def built(small_dataset):
    from services.trainer.construction import build

    return {m: build(small_dataset, m) for m in ("paper", "structured")}


@pytest.fixture
def dataset_file(tmp_path, small_dataset):
    return small_dataset.save(tmp_path / "small.npz")
