"""Exact manifold transport: what the trainer builds is what the controller rebuilds.

Every construction the trainer offers goes through the real store (HTTP through uvicorn,
SQLite and PostgreSQL) as its document, comes back from ``GET /manifolds/<name>/document``
and is rebuilt with ``Manifold.from_dict``: the conventions are the same and ``evaluate``
on a grid over time x radius agrees to 1e-12 (beyond the trained radii too, where the
radius map extrapolates).
"""

from __future__ import annotations

import numpy as np
import pytest

from shared.construction import PaperConfig, StructuredConfig, build
from shared.store_client import StoreClient
from tests.services.store.helpers import TOKEN

CONSTRUCTIONS = {
    "paper": ("paper", None),
    "paper-radius-scaled": ("paper", PaperConfig(radius_scale=3.0)),
    "structured": ("structured", None),
    "structured-untied": ("structured", StructuredConfig(tie_radius=False)),
}


@pytest.fixture(scope="module")
def constructions(small_dataset):
    return {
        name: build(small_dataset, method, config, max_iter=40).manifold
        for name, (method, config) in CONSTRUCTIONS.items()
    }


@pytest.mark.parametrize("name", list(CONSTRUCTIONS))
def test_every_construction_round_trips_exactly(store, constructions, name) -> None:
    built = constructions[name]
    with StoreClient(url=store.url, token=TOKEN) as client:
        created = client.upload(name, built, method=built.method)
        document = client.document(name, created["version"])
        rebuilt, version = client.load_manifold(name)
    assert version == created["version"]
    assert document == built.to_dict()  # the store returns the document unchanged
    assert rebuilt.conventions() == built.conventions()
    np.testing.assert_array_equal(rebuilt.radius_knots_latent, built.radius_knots_latent)
    phase, radius = np.meshgrid(np.linspace(0.0, 1.0, 21), np.linspace(1.2, 3.3, 15))
    np.testing.assert_allclose(
        rebuilt.evaluate(phase, radius), built.evaluate(phase, radius), rtol=0, atol=1e-12
    )


def test_the_untied_construction_has_a_nonlinear_radius_map(constructions) -> None:
    # what the metrics-based transport lost: per-radius knots, not one scale and offset
    knots = constructions["structured-untied"]
    slopes = np.diff(knots.radius_knots_latent) / np.diff(knots.radius_knots_cm)
    assert len(knots.radius_knots_cm) > 2 and np.ptp(slopes) > 1e-6
