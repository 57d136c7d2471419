"""The contextual ProMP baseline: fitting, conditioning, serialisation, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from movement_primitives.promp import ProMP

from shared.dataset import DatasetError, Demonstration
from shared.promp import (
    BaselineError,
    ContextualProMP,
    _promp_weights,
    time_normalised_phase,
)
from shared.synthetic import ideal_posture


def _mean_movement(seqs, phase: np.ndarray) -> np.ndarray:
    """Mean over ``seqs`` of each time-normalised sequence, interpolated at ``phase``."""
    curves = []
    for s in seqs:
        t = time_normalised_phase(s)
        curves.append(np.column_stack([np.interp(phase, t, s.postures[:, j]) for j in range(24)]))
    return np.mean(curves, axis=0)


def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))


@pytest.fixture(scope="module")
def fitted(synthetic_dataset) -> ContextualProMP:
    return ContextualProMP().fit(synthetic_dataset)


def test_time_normalised_phase(synthetic_dataset) -> None:
    for s in synthetic_dataset.sequences:
        t = time_normalised_phase(s)
        assert t[0] == 0.0 and t[-1] == 1.0
        assert np.all(np.diff(t) > 0)


def test_weights_equal_the_librarys(synthetic_dataset) -> None:
    s = synthetic_dataset.sequences[4]
    promp = ProMP(n_dims=24, n_weights_per_dim=12)
    T = time_normalised_phase(s)
    expected = promp.weights(T.copy(), s.postures, lmbda=1e-6)
    np.testing.assert_allclose(_promp_weights(promp, T, s.postures, 1e-6), expected, atol=1e-10)
    model = ContextualProMP(12).fit(synthetic_dataset)
    phase = np.linspace(0.0, 1.0, 37)
    np.testing.assert_allclose(
        model._trajectory_at(phase, expected),
        promp.trajectory_from_weights(phase.copy(), expected),
        atol=1e-12,
    )


def test_conditioning_at_a_trained_radius_gives_its_mean_movement(
    synthetic_dataset, fitted
) -> None:
    for radius, seqs in synthetic_dataset.by_radius().items():
        phase, q = fitted.trajectory(radius, steps=60)
        assert q.shape == (60, 24)
        np.testing.assert_allclose(phase, np.linspace(0, 1, 60))
        err = _rms_deg(q, _mean_movement(seqs, phase))
        # The mean of 3 demonstrations still has ~0.3 deg of their 0.5 deg joint noise.
        assert err < 0.8, (radius, err)
        # ... and is clearly closer to its own radius' mean than to a neighbour's.
        other = synthetic_dataset.by_radius()[2.5 if radius != 2.5 else 3.0]
        assert _rms_deg(q, _mean_movement(other, phase)) > 2 * err


def test_interpolates_between_radii_smoothly(fitted) -> None:
    qs = [fitted.trajectory(r, 40)[1] for r in np.linspace(1.5, 3.5, 9)]
    steps = [_rms_deg(a, b) for a, b in zip(qs, qs[1:], strict=False)]
    assert max(steps) < 3 * min(steps)  # no jumps between neighbouring radii


def test_evaluate_shapes_and_clipping(fitted) -> None:
    assert fitted.evaluate(0.3, 2.0).shape == (24,)
    assert fitted.evaluate(np.zeros((3, 4)), 2.0).shape == (3, 4, 24)
    np.testing.assert_allclose(fitted.evaluate(1.5, 2.0), fitted.evaluate(1.0, 2.0))
    np.testing.assert_allclose(fitted.evaluate(-0.5, 2.0), fitted.evaluate(0.0, 2.0))


def test_project_phase_recovers_the_phase(fitted) -> None:
    truth = np.linspace(0.05, 0.95, 19)
    q = fitted.evaluate(truth, 2.25)
    phase, residual = fitted.project_phase(q, 2.25)
    np.testing.assert_allclose(phase, truth, atol=2e-3)
    assert np.all(residual < np.radians(0.1))


def test_fit_is_deterministic(synthetic_dataset, fitted) -> None:
    again = ContextualProMP().fit(synthetic_dataset)
    np.testing.assert_array_equal(again.trajectory(2.2)[1], fitted.trajectory(2.2)[1])


@pytest.mark.parametrize("n_components", [1, 3])
def test_other_component_counts(synthetic_dataset, n_components) -> None:
    model = ContextualProMP(10, n_components).fit(synthetic_dataset)
    q = model.trajectory(2.0, 30)[1]
    assert np.all(np.isfinite(q))
    truth = ideal_posture(np.linspace(0, 0.92, 30), 2.0)  # sequences cover ~88-96 %
    assert _rms_deg(q, truth) < 8.0


def test_dict_round_trip(fitted) -> None:
    doc = json.loads(json.dumps(fitted.to_dict()))
    back = ContextualProMP.from_dict(doc)
    np.testing.assert_allclose(back.trajectory(2.7)[1], fitted.trajectory(2.7)[1], atol=1e-12)
    assert back.radii_ == fitted.radii_
    with pytest.raises(BaselineError, match="format"):
        ContextualProMP.from_dict({"format": "something else"})
    with pytest.raises(BaselineError, match="malformed"):
        ContextualProMP.from_dict({**doc, "basis": "nope", "gmm": {}})


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"n_weights_per_dim": 1}, "n_weights_per_dim"),
        ({"n_weights_per_dim": 2.5}, "n_weights_per_dim"),
        ({"n_components": 0}, "n_components"),
        ({"max_pca": 0}, "max_pca"),
        ({"pca_variance": 1.5}, "pca_variance"),
        ({"ridge": -1.0}, "ridge"),
        ({"shrinkage": "yes"}, "shrinkage"),
        ({"random_state": -3}, "random_state"),
    ],
)
def test_bad_parameters_name_themselves(kwargs, name) -> None:
    with pytest.raises(BaselineError, match=name):
        ContextualProMP(**kwargs)


def test_bad_data_and_radius(synthetic_dataset, fitted) -> None:
    with pytest.raises(DatasetError, match="data has no sequences"):
        ContextualProMP().fit([])
    with pytest.raises(DatasetError, match=r"data\[1\]"):
        ContextualProMP().fit([synthetic_dataset.sequences[0], "not a sequence"])
    with pytest.raises(DatasetError, match="data must be a Dataset"):
        ContextualProMP().fit(synthetic_dataset.sequences[0])
    with pytest.raises(DatasetError, match="data must be a Dataset"):
        ContextualProMP().fit(42)
    with pytest.raises(BaselineError, match="at least 2 sequences"):
        ContextualProMP().fit(synthetic_dataset.sequences[:1])
    tiny = Demonstration(99, 2.0, np.zeros((2, 24)), np.array([0.0, 1.0]), np.zeros(2))
    with pytest.raises(BaselineError, match="fewer than 3 postures"):
        ContextualProMP().fit([synthetic_dataset.sequences[0], tiny])
    with pytest.raises(BaselineError, match="not fitted"):
        ContextualProMP().trajectory(2.0)
    for bad in (float("nan"), -1.0, 0.0, "x", None):
        with pytest.raises(BaselineError, match="radius_cm"):
            fitted.trajectory(bad)
    with pytest.raises(BaselineError, match="steps"):
        fitted.trajectory(2.0, steps=1)
    with pytest.raises(BaselineError, match="radius_cm must be a scalar"):
        fitted.evaluate(0.5, [2.0, 3.0])
    with pytest.raises(BaselineError, match="phase"):
        fitted.evaluate(np.nan, 2.0)
