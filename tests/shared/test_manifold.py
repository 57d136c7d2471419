"""shared.manifold: the conventions consumers rely on, for both methods."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shared.manifold import Manifold, ManifoldError


@pytest.fixture(params=["paper", "structured"])
def manifold(request, built) -> Manifold:
    return built[request.param].manifold


def test_evaluate_shapes_and_broadcasting(manifold):
    assert manifold.evaluate(0.3, 2.0).shape == (24,)
    assert manifold.evaluate([0.1, 0.2, 0.3], 2.0).shape == (3, 24)
    assert manifold.evaluate(np.zeros((2, 5)), np.full((2, 5), 2.5)).shape == (2, 5, 24)
    with pytest.raises(ManifoldError):
        manifold.evaluate(float("nan"), 2.0)


def test_phase_conventions(manifold):
    p = np.array([0.0, 0.25, 0.5, 0.99])
    np.testing.assert_allclose(manifold.latent_to_phase(manifold.phase_to_latent(p)), p, atol=1e-12)
    if manifold.is_periodic:
        np.testing.assert_allclose(manifold.evaluate(1.25, 2.0), manifold.evaluate(0.25, 2.0))
        np.testing.assert_allclose(manifold.evaluate(1.0, 2.0), manifold.evaluate(0.0, 2.0))
    else:
        lo, hi = manifold.ukr.X_[:, 0].min(), manifold.ukr.X_[:, 0].max()
        assert float(manifold.phase_to_latent(0.0)) == pytest.approx(lo)
        assert float(manifold.phase_to_latent(1.0)) == pytest.approx(hi)
        assert float(manifold.phase_to_latent(1.5)) == pytest.approx(hi)  # clipped


def test_radius_maps_round_trip(manifold):
    r = np.array([1.5, 1.75, 2.0, 3.0])
    z = manifold.radius_to_latent(r)
    np.testing.assert_allclose(manifold.latent_to_radius(z), r)
    np.testing.assert_allclose(z, manifold.radius_scale * r)
    assert manifold.latent_to_phase(manifold.phase_to_latent(0.5)) == pytest.approx(0.5)
    lo, hi = manifold.radius_range
    assert lo == pytest.approx(1.5) and hi == pytest.approx(3.0)


def test_project_recovers_phase_and_radius(manifold):
    q = manifold.evaluate(0.4, 2.0)
    phase, radius, residual = manifold.project(q)
    assert residual < 0.02
    assert radius == pytest.approx(2.0, abs=0.15)
    assert phase == pytest.approx(0.4, abs=0.05)
    ph, res = manifold.project_phase(manifold.evaluate([0.2, 0.6], 2.5), 2.5)
    np.testing.assert_allclose(ph, [0.2, 0.6], atol=0.01)
    assert np.all(res < 0.02)


def test_trajectory(manifold):
    phase, postures = manifold.trajectory(2.0, steps=50)
    assert postures.shape == (50, 24)
    if manifold.is_periodic:
        np.testing.assert_allclose(phase, np.arange(50) / 50)
    else:
        assert phase[0] == 0.0 and phase[-1] == 1.0
    with pytest.raises(ManifoldError):
        manifold.trajectory(2.0, steps=1)


def test_dict_round_trip_is_json_and_exact(manifold):
    doc = json.loads(json.dumps(manifold.to_dict()))
    assert doc["format"] == "mm-ukr"
    conv = doc["manifold"]
    assert conv["method"] == manifold.method and conv["time"]["periodic"] is manifold.is_periodic
    assert not any(k.startswith("manifold.") for k in doc["params"])  # stored once
    back = Manifold.from_dict(doc)
    assert back.conventions() == manifold.conventions()
    np.testing.assert_array_equal(
        back.evaluate([0.1, 0.7], 2.2), manifold.evaluate([0.1, 0.7], 2.2)
    )


def test_version_1_documents_still_load(manifold):
    # conventions version 1 travelled as flat manifold.* params of the UKR
    doc = manifold.ukr.to_dict()
    doc["params"] = {
        **doc["params"],
        "manifold.version": 1,
        "manifold.method": manifold.method,
        "manifold.phase_origin": manifold.phase_origin,
        "manifold.phase_span": manifold.phase_span,
        "manifold.radius_knots_cm": manifold.radius_knots_cm.tolist(),
        "manifold.radius_knots_latent": manifold.radius_knots_latent.tolist(),
    }
    back = Manifold.from_dict(doc)
    assert back.phase_origin == manifold.phase_origin and back.phase_span == manifold.phase_span
    np.testing.assert_array_equal(back.radius_knots_latent, manifold.radius_knots_latent)


def test_plain_ukr_document_gets_default_conventions(built):
    plain = built["paper"].manifold.ukr.to_dict()
    m = Manifold.from_dict(plain)
    assert m.method == "paper" and m.radius_scale == 1.0


def test_bad_documents():
    with pytest.raises(ManifoldError):
        Manifold.from_dict({"format": "mm-ukr"})
    with pytest.raises(ManifoldError):
        Manifold.from_dict([])  # type: ignore[arg-type]


def test_bad_conventions_name_the_problem(built):
    doc = built["structured"].manifold.to_dict()
    for broken, match in (
        ({**doc, "manifold": "x"}, "must be an object"),
        ({**doc, "manifold": {**doc["manifold"], "version": 99}}, "too new"),
        ({**doc, "manifold": {**doc["manifold"], "time": {}}}, "malformed"),
        ({**doc, "manifold": {**doc["manifold"], "parameters": []}}, "parameter axes"),
    ):
        with pytest.raises(ManifoldError, match=match):
            Manifold.from_dict(broken)
