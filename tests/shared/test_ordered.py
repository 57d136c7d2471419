"""Order-preserving UKR training (the paper method's fits)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.ordered import (
    _OrderedParams,
    _Squash,
    fit_order_preserving,
    monotone_initialisation,
)
from shared.ukr import objective


def _ids():
    return np.array([3] * 5 + [1] * 4 + [7] * 6)  # labels out of order, on purpose


def test_parameters_round_trip_and_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    ids = _ids()
    params = _OrderedParams(ids)
    x = np.concatenate([np.sort(rng.normal(size=n)) for n in (5, 4, 6)])
    theta = params.from_x(x)
    np.testing.assert_allclose(params.to_x(theta), x, atol=1e-12)
    g = rng.normal(size=len(x))  # d(g . x)/d theta
    eps = 1e-6
    numeric = np.array(
        [(params.to_x(theta + eps * e) @ g - params.to_x(theta - eps * e) @ g) / (2 * eps)
         for e in np.eye(len(theta))]
    )  # fmt: skip
    np.testing.assert_allclose(params.gradient(theta, g), numeric, atol=1e-7)


def test_squash_chain_rule():
    squash = _Squash((-1.0, 11.0))
    z = np.linspace(-3, 3, 7)
    g = np.arange(7.0)
    eps = 1e-6
    numeric = (squash.to_x(z + eps) - squash.to_x(z - eps)) / (2 * eps) * g
    np.testing.assert_allclose(squash.chain(z, g), numeric, rtol=1e-6)
    np.testing.assert_allclose(squash.to_x(squash.from_x(np.array([0.0, 5.0, 10.0]))),
                               [0.0, 5.0, 10.0], atol=1e-9)  # fmt: skip


def test_monotone_initialisation_is_strictly_increasing_and_close():
    x = np.array([0.0, 1.0, 0.8, 2.0, 2.0, 3.0, 5.0, 4.0, 6.0])
    ids = np.zeros(len(x), dtype=int)
    m = monotone_initialisation(x, ids)
    assert np.all(np.diff(m) > 0)
    assert np.abs(m - x).max() < 0.6  # the violators are pooled, the rest kept


def test_training_keeps_order_bounds_and_lowers_the_objective():
    # a loop with a nearly still stretch, two noisy repetitions
    rng = np.random.default_rng(1)
    s = np.concatenate([np.linspace(0, 0.4, 12), np.full(10, 0.4), np.linspace(0.4, 1, 14)])
    curve = np.column_stack([np.cos(2 * np.pi * s), np.sin(2 * np.pi * s), s])
    Y = np.vstack([curve + 0.01 * rng.normal(size=curve.shape) for _ in range(2)])
    ids = np.repeat([0, 1], len(s))
    X0 = np.concatenate([np.linspace(0, 10, len(s))] * 2)[:, None]
    before, _ = objective(X0, Y, sequence_ids=ids)
    model = fit_order_preserving(Y, X0, ids, bounds=(-1.0, 11.0), max_iter=60)
    after, _ = objective(model.X_, Y, sequence_ids=ids)
    assert after < before
    for k in (0, 1):
        t = model.X_[ids == k, 0]
        assert np.all(np.diff(t) > 0)
        assert t.min() > -1.0 and t.max() < 11.0
    # the wrapped estimator reconstructs with exactly these latents
    np.testing.assert_allclose(model.inverse_transform(model.X_[:3]).shape, (3, 3))


def test_non_monotone_start_is_accepted():
    rng = np.random.default_rng(2)
    Y = rng.normal(size=(20, 4))
    X0 = rng.permutation(np.linspace(0, 10, 20))[:, None]  # no order at all
    model = fit_order_preserving(Y, X0, np.zeros(20, dtype=int), bounds=(-1.0, 11.0),
                                 max_iter=5)  # fmt: skip
    assert np.all(np.diff(model.X_[:, 0]) > 0)


@pytest.mark.parametrize("bounds", [None, (-1.0, 11.0)])
def test_no_iterations_keeps_the_initialisation(bounds):
    X0 = np.linspace(0, 10, 8)[:, None]
    model = fit_order_preserving(np.eye(8), X0, np.zeros(8, dtype=int), bounds=bounds,
                                 max_iter=0)  # fmt: skip
    np.testing.assert_allclose(model.X_, X0, atol=1e-9)
