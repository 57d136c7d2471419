"""The functional core: value, exact gradient, leave-K-out semantics, periodicity, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.ukr import objective, objective_reference

from .conftest import bruteforce_objective, central_differences

KERNELS = ("gaussian", "quartic")


def _problem(rng, n_seq=4, n_per=7, D=3, periodic=False):
    """Latent points along parallel noisy paths (neighbours within and across sequences)."""
    t = np.tile(np.linspace(0.0, 2.4, n_per), n_seq)
    s = np.repeat(np.arange(n_seq), n_per)
    X = np.column_stack([t, 0.35 * s]) + 0.05 * rng.normal(size=(n_seq * n_per, 2))
    if periodic:
        X[:, 1] = np.mod(X[:, 1], 1.0)
    Y = np.column_stack([np.sin(1.3 * X[:, 0]), np.cos(X[:, 1] * 2.0), X[:, 0] * X[:, 1]])[:, :D]
    Y = Y + 0.05 * rng.normal(size=Y.shape)
    return X, Y, s


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("leave_out", [0, 1, 3])
@pytest.mark.parametrize("with_ids", [False, True])
@pytest.mark.parametrize("periodic", [None, {1: 1.0}])
def test_gradient_matches_central_differences(rng, kernel, leave_out, with_ids, periodic):
    X, Y, s = _problem(rng, periodic=periodic is not None)
    kw = dict(
        kernel=kernel,
        leave_out=leave_out,
        sequence_ids=s if with_ids else None,
        periodic=periodic,
        periodic_width=0.15,
    )
    value, grad = objective(X, Y, **kw)
    fd = central_differences(lambda Z: objective(Z, Y, **kw)[0], X)
    assert value > 0
    scale = np.abs(grad).max()
    assert scale > 1e-3  # a meaningful gradient, not a trivially zero one
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * scale)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("leave_out", [0, 1, 3])
@pytest.mark.parametrize("periodic", [None, {0: 3.0}])
def test_fast_equals_plain_reference(rng, kernel, leave_out, periodic):
    X, Y, s = _problem(rng)
    kw = dict(kernel=kernel, leave_out=leave_out, sequence_ids=s, periodic=periodic)
    v, g = objective(X, Y, **kw)
    vr, gr = objective_reference(X, Y, **kw)
    assert v == pytest.approx(vr, rel=1e-12)
    np.testing.assert_allclose(g, gr, rtol=1e-9, atol=1e-12 * np.abs(gr).max())


@pytest.mark.parametrize("kernel", KERNELS)
def test_reference_gradient_matches_central_differences(rng, kernel):
    X, Y, s = _problem(rng, periodic=True)
    kw = dict(kernel=kernel, leave_out=2, sequence_ids=s, periodic={1: 1.0}, periodic_width=0.2)
    _, grad = objective_reference(X, Y, **kw)
    fd = central_differences(lambda Z: objective_reference(Z, Y, **kw)[0], X)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8 * np.abs(grad).max())


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("periodic", [None, {1: 1.0}])
def test_leave_one_out_equals_literal_eq4(rng, kernel, periodic):
    X, Y, s = _problem(rng, periodic=periodic is not None)
    kw = dict(kernel=kernel, sequence_ids=s, periodic=periodic, periodic_width=0.15)
    value, _ = objective(X, Y, leave_out=1, **kw)
    assert value == pytest.approx(bruteforce_objective(X, Y, leave_out=1, **kw), rel=1e-12)


@pytest.mark.parametrize("leave_out", [0, 2, 3])
def test_leave_k_out_equals_literal_eq4(rng, leave_out):
    X, Y, s = _problem(rng)
    for ids in (None, s):
        value, _ = objective(X, Y, leave_out=leave_out, sequence_ids=ids)
        expected = bruteforce_objective(X, Y, leave_out=leave_out, sequence_ids=ids)
        assert value == pytest.approx(expected, rel=1e-12)


def test_leave_out_stays_within_a_sequence(rng):
    # rows 6 and 7 are adjacent but belong to different sequences: with ids they must not
    # exclude each other, without ids (one sequence) they do.
    X, Y, s = _problem(rng)
    with_ids, _ = objective(X, Y, leave_out=2, sequence_ids=s)
    without, _ = objective(X, Y, leave_out=2)
    assert with_ids != pytest.approx(without, rel=1e-6)
    assert with_ids == pytest.approx(bruteforce_objective(X, Y, leave_out=2, sequence_ids=s))


def test_sequence_ids_need_not_be_contiguous(rng):
    # Interleave the rows of the four sequences, keeping each sequence's own order: the
    # position of a sample within its sequence, hence the mask, is unchanged.
    X, Y, s = _problem(rng)
    position = np.tile(np.arange(7), 4)
    order = np.argsort(position * 10 + s, kind="stable")
    assert not np.all(np.diff(s[order]) >= 0)  # really interleaved
    v_contiguous, _ = objective(X, Y, leave_out=3, sequence_ids=s)
    v_interleaved, _ = objective(X[order], Y[order], leave_out=3, sequence_ids=s[order])
    assert v_interleaved == pytest.approx(v_contiguous, rel=1e-12)


def test_without_cross_validation_the_bandwidth_collapses(rng):
    # Notes: with K = 0 R is minimised by collapsing the bandwidth (spreading the latents).
    X, Y, _ = _problem(rng)
    assert objective(X * 100.0, Y, leave_out=0)[0] < 1e-12
    # leave-one-out: spreading leaves each sample to its nearest neighbour, never itself
    assert objective(X * 100.0, Y, leave_out=1)[0] > 0.05 * objective(X, Y, leave_out=1)[0]


@pytest.mark.parametrize("kernel", KERNELS)
def test_periodic_invariances(rng, kernel):
    X, Y, s = _problem(rng, periodic=True)
    kw = dict(kernel=kernel, leave_out=1, sequence_ids=s, periodic={1: 1.0}, periodic_width=0.15)
    v, g = objective(X, Y, **kw)
    shifted = X.copy()
    shifted[::3, 1] += 1.0  # one period on some samples
    shifted[1::3, 1] -= 2.0  # two periods back on others
    v2, g2 = objective(shifted, Y, **kw)
    assert v2 == pytest.approx(v, rel=1e-12)
    np.testing.assert_allclose(g2, g, atol=1e-12)
    rotated = X.copy()
    rotated[:, 1] += 0.37  # a global rotation of the phase
    v3, g3 = objective(rotated, Y, **kw)
    assert v3 == pytest.approx(v, rel=1e-12)
    np.testing.assert_allclose(g3, g, atol=1e-12)


def test_periodic_width_sets_the_local_bandwidth(rng):
    # For small differences the periodic term equals ((x_i - x_j) / (w T))^2.
    X = np.column_stack([np.linspace(0, 0.05, 12)])
    Y = rng.normal(size=(12, 2))
    T, w = 2.0, 0.4
    v_periodic, _ = objective(X, Y, periodic={0: T}, periodic_width=w)
    v_scaled, _ = objective(X / (w * T), Y)
    assert v_periodic == pytest.approx(v_scaled, rel=1e-3)


def test_float32_is_close_to_float64(rng):
    X, Y, s = _problem(rng)
    v64, g64 = objective(X, Y, sequence_ids=s)
    v32, g32 = objective(X, Y, sequence_ids=s, dtype="float32")
    assert v32 == pytest.approx(v64, rel=1e-5)
    np.testing.assert_allclose(g32, g64, atol=1e-4 * np.abs(g64).max())


def test_quartic_isolated_sample_falls_back_to_nearest(rng):
    X, Y, _ = _problem(rng)
    N = len(X)
    X[0] = [10.0, 10.0]  # no other sample within the kernel support
    value, grad = objective(X, Y, kernel="quartic")
    assert np.isfinite(value) and np.isfinite(grad).all()
    np.testing.assert_array_equal(grad[0], [0.0, 0.0])  # a locally constant term
    nearest = 1 + int(np.argmin(((X[1:] - X[0]) ** 2).sum(1)))
    rest = bruteforce_objective(X[1:], Y[1:], kernel="quartic")
    own = float(((Y[0] - Y[nearest]) ** 2).sum())
    assert value == pytest.approx(((N - 1) * rest + own) / N, rel=1e-12)


def test_quartic_fallback_is_continuous_at_the_support_border(rng):
    X, Y, _ = _problem(rng)
    last = int(np.argmax(X[:, 0]))  # beyond it, a point at distance ~1 has no other neighbour
    values = []
    for dist in (0.99999, 1.00001):
        Xs = X.copy()
        Xs[0] = X[last] + [dist, 0.0]
        values.append(objective(Xs, Y, kernel="quartic")[0])
    assert values[0] == pytest.approx(values[1], rel=1e-6)


def test_gaussian_far_sample_is_exact(rng):
    # exp(-d/2) underflows for d > ~1500: that column is recomputed with a shifted exponent.
    X, Y, _ = _problem(rng)
    N = len(X)
    X[0] = [60.0, 0.0]
    value, grad = objective(X, Y)
    d = ((X[1:] - X[0]) ** 2).sum(1)
    b = np.exp(-(d - d.min()) / 2.0)
    b /= b.sum()
    own = float(((Y[0] - b @ Y[1:]) ** 2).sum())
    rest = bruteforce_objective(X[1:], Y[1:])
    assert value == pytest.approx(((N - 1) * rest + own) / N, rel=1e-12)
    fd = central_differences(lambda Z: objective(Z, Y)[0], X, h=1e-5)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.abs(grad).max())
    assert abs(grad[0]).max() > 0  # the far sample still feels its nearest neighbours


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(kernel="cubic"), "kernel"),
        (dict(leave_out=-1), "leave_out"),
        (dict(leave_out=1.5), "leave_out"),
        (dict(leave_out="1"), "The 'leave_out' parameter of objective must be an int"),
        (dict(sequence_ids=np.zeros(5)), "sequence_ids"),
        (dict(sequence_ids=np.full(28, 0.5)), "sequence_ids"),
        (dict(sequence_ids=np.array(["a"] * 28)), "sequence_ids"),
        (dict(periodic={2: 1.0}), "periodic"),
        (dict(periodic={0: -1.0}), "periodic"),
        (dict(periodic={0: 1.0}, periodic_width=0.0), "periodic_width"),
        (dict(dtype="float16"), "dtype"),
        (dict(leave_out=29), "leave_out"),
    ],
)
def test_invalid_arguments_name_the_parameter(rng, kwargs, message):
    X, Y, _ = _problem(rng)
    with pytest.raises(ValueError, match=message):
        objective(X, Y, **kwargs)


@pytest.mark.parametrize(
    ("X", "Y", "message"),
    [
        (np.zeros((5, 2)), np.zeros((6, 3)), "same number of rows"),
        (np.zeros(5), np.zeros((5, 3)), "X must be a 2-D"),
        (np.zeros((5, 2)), np.full((5, 3), np.nan), "Y contains NaN"),
        (np.full((5, 2), np.inf), np.zeros((5, 3)), "X contains NaN or infinite"),
        (np.zeros((1, 2)), np.zeros((1, 3)), "at least 2"),
        ("abc", np.zeros((5, 3)), "X must be a numeric array"),
    ],
)
def test_invalid_arrays(X, Y, message):
    with pytest.raises(ValueError, match=message):
        objective(X, Y)


def test_value_matches_definition_for_a_tiny_case():
    # Three collinear samples, leave-one-out, Gaussian kernel, by hand.
    X = np.array([[0.0], [1.0], [3.0]])
    Y = np.array([[0.0], [1.0], [2.0]])
    k = lambda d2: math.exp(-d2 / 2.0)  # noqa: E731
    f0 = (k(1) * 1 + k(9) * 2) / (k(1) + k(9))
    f1 = (k(1) * 0 + k(4) * 2) / (k(1) + k(4))
    f2 = (k(9) * 0 + k(4) * 1) / (k(9) + k(4))
    expected = ((0 - f0) ** 2 + (1 - f1) ** 2 + (2 - f2) ** 2) / 3
    assert objective(X, Y)[0] == pytest.approx(expected, rel=1e-14)
