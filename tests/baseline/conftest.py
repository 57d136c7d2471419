"""Seeded synthetic datasets for the baseline tests."""

from __future__ import annotations

import pytest

from shared.synthetic import make_dataset
from shared.ukr import limit_blas_threads


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    # Small problems: one BLAS thread is faster on a busy machine (and deterministic).
    with limit_blas_threads(1):
        yield


@pytest.fixture(scope="session")
def dataset():
    """The default-like layout, smaller: 5 radii x 3 sequences of 30-40 postures."""
    return make_dataset(sequences_per_radius=3, seed=5, n_range=(30, 40))


@pytest.fixture(scope="session")
def small_dataset():
    """4 radii x 2 sequences (two inner radii for leave-one-radius-out), as the trainer tests."""
    return make_dataset((1.5, 2.0, 2.5, 3.0), sequences_per_radius=2, seed=3, n_range=(30, 36))
