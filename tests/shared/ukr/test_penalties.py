"""Structural penalties: values on simple cases and exact gradients."""

from __future__ import annotations

import numpy as np
import pytest

from shared.ukr import constancy_penalty, order_penalty

from .conftest import central_differences


def _latents(rng, periodic=False):
    s = np.repeat(np.arange(3), 6)
    t = np.tile(np.linspace(0.0, 1.0, 6), 3) + 0.2 * rng.normal(size=18)
    r = 0.5 * s + 0.1 * rng.normal(size=18)
    X = np.column_stack([t, r])
    if periodic:
        X[:, 0] = np.mod(X[:, 0], 1.0)
    return X, s


@pytest.mark.parametrize("kind", ["one_sided", "uniform"])
@pytest.mark.parametrize("periodic", [None, {0: 1.0}])
@pytest.mark.parametrize("with_ids", [False, True])
def test_order_penalty_gradient(rng, kind, periodic, with_ids):
    X, s = _latents(rng, periodic=periodic is not None)
    ids = s if with_ids else None
    kw = dict(dims=(0,), periodic=periodic, kind=kind)
    value, grad = order_penalty(X, ids, **kw)
    assert value > 0
    fd = central_differences(lambda Z: order_penalty(Z, ids, **kw)[0], X)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
    assert np.all(grad[:, 1] == 0)


@pytest.mark.parametrize("with_ids", [False, True])
def test_constancy_penalty_gradient(rng, with_ids):
    X, s = _latents(rng)
    ids = s if with_ids else None
    value, grad = constancy_penalty(X, ids, dims=(1,))
    fd = central_differences(lambda Z: constancy_penalty(Z, ids, dims=(1,))[0], X)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
    assert value > 0 and np.all(grad[:, 0] == 0)


def test_order_penalty_values():
    ids = np.array([0, 0, 0, 1, 1, 1])
    forward = np.array([[0.0], [0.1], [0.3], [0.0], [0.5], [0.6]])
    assert order_penalty(forward, ids)[0] == 0.0
    backward = forward.copy()
    backward[1] = 0.4  # steps +0.4, -0.1 in sequence 0
    assert order_penalty(backward, ids)[0] == pytest.approx(0.01)
    # the jump between sequences (0.3 -> 0.0) is not a step of either sequence
    assert order_penalty(forward, None)[0] == pytest.approx(0.09)
    even = np.array([[0.0], [0.2], [0.4], [1.0], [1.5], [2.0]])
    assert order_penalty(even, ids, kind="uniform")[0] == pytest.approx(0.0, abs=1e-24)
    assert order_penalty(forward, ids, kind="uniform")[0] == pytest.approx(2 * 0.05**2 + 2 * 0.2**2)


def test_order_penalty_wraps_periodic_steps():
    across_seam = np.array([[0.90], [0.95], [0.02], [0.07]])
    assert order_penalty(across_seam, periodic={0: 1.0})[0] == pytest.approx(0.0)
    assert order_penalty(across_seam)[0] == pytest.approx(0.93**2)
    uneven, _ = order_penalty(across_seam, periodic={0: 1.0}, kind="uniform")
    assert uneven == pytest.approx(2 * (0.05 - 0.0566667) ** 2 + (0.07 - 0.0566667) ** 2, rel=1e-4)


def test_constancy_penalty_values():
    ids = np.array([0, 0, 1, 1, 1])
    X = np.array([[0.0, 1.0], [5.0, 1.0], [0.0, 2.0], [1.0, 2.0], [2.0, 2.0]])
    assert constancy_penalty(X, ids, dims=(1,))[0] == 0.0
    assert constancy_penalty(X, ids, dims=(0,))[0] == pytest.approx(2 * 2.5**2 + 2.0)
    assert constancy_penalty(X, ids)[0] == pytest.approx(2 * 2.5**2 + 2.0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda X: order_penalty(X, dims=(2,)), "dims"),
        (lambda X: order_penalty(X, kind="both"), "kind"),
        (lambda X: order_penalty(X, np.zeros(3)), "sequence_ids"),
        (lambda X: constancy_penalty(X, dims=(-1,)), "dims"),
        (lambda X: constancy_penalty(X[:, 0]), "X must be a 2-D"),
    ],
)
def test_penalty_validation(rng, call, message):
    X, _ = _latents(rng)
    with pytest.raises(ValueError, match=message):
        call(X)
