"""Toy recovery: time-warped noisy sequences of a known curve/loop, fitted, order recovered.

The initialisation is the paper's (equidistant latents in sample order), which is wrong
because every sequence has its own time warp (and, for the curve, its own start and end
phase): the tests check that the initial order is measurably wrong and that the fit
makes the latent order match the true one (Spearman rank correlation > 0.99).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from shared.ukr import UKR
from shared.ukr._synthetic import toy_sequences


def circular_rank_correlation(x: np.ndarray, t: np.ndarray, period: float = 1.0) -> float:
    """Spearman correlation of ``t`` with ``x`` unwrapped next to ``t`` after removing the
    best global rotation (the only invariances of a periodic latent)."""
    offset = np.angle(np.mean(np.exp(2j * np.pi * (x - t) / period))) * period / (2 * np.pi)
    residual = (x - offset - t + period / 2) % period - period / 2
    return float(spearmanr(t + residual, t).statistic)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("leave_out", [1, 2])
def test_curve_order_is_recovered(seed, leave_out):
    data = toy_sequences(6, 40, 24, warp=0.9, jitter=0.15, noise=0.03, seed=seed)
    X0 = 10.0 * data.tau[:, None]
    rho0 = spearmanr(X0[:, 0], data.t).statistic
    model = UKR(n_components=1, init="given", leave_out=leave_out).fit(
        data.Y, X0=X0, sequence_ids=data.sequence_ids
    )
    rho = spearmanr(model.X_[:, 0], data.t).statistic
    assert rho0 < 0.985
    assert rho > 0.99
    assert model.cv_error_ < 0.2 * model.objective_history_[0]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("kernel", ["gaussian", "quartic"])
def test_periodic_loop_order_is_recovered(seed, kernel):
    data = toy_sequences(6, 40, 24, periodic=True, warp=0.9, noise=0.03, seed=seed)
    X0 = data.tau[:, None]
    model = UKR(n_components=1, init="given", kernel=kernel, periodic={0: 1.0}).fit(
        data.Y, X0=X0, sequence_ids=data.sequence_ids
    )
    assert circular_rank_correlation(X0[:, 0], data.t) < 0.99
    assert circular_rank_correlation(model.X_[:, 0], data.t) > 0.99
    # no seam: the first and last samples of each sequence are close on the circle
    for k in range(6):
        x = model.X_[data.sequence_ids == k, 0]
        assert abs((x[0] - x[-1] + 0.5) % 1.0 - 0.5) < 0.1


def test_loop_from_pca_angle_initialisation():
    data = toy_sequences(6, 40, 24, periodic=True, n_harmonics=2, warp=0.9, noise=0.03, seed=0)
    model = UKR(n_components=1, periodic={0: 1.0}).fit(data.Y, sequence_ids=data.sequence_ids)
    # PCA's angle may run either way round
    rho = max(circular_rank_correlation(s * model.X_[:, 0], data.t) for s in (1.0, -1.0))
    assert rho > 0.99


def test_two_dimensional_manifold_with_a_tied_radius():
    """The trainer's set-up: time free, radius tied to each sequence's known radius."""
    data = toy_sequences(10, 30, 24, radii=(1.5, 2.0, 2.5, 3.0, 3.5), warp=0.9, noise=0.03, seed=4)
    X0 = np.column_stack([10.0 * data.tau, 4.0 * (data.r - 1.5)])
    model = UKR(init="given", fixed_dims=(1,)).fit(data.Y, X0=X0, sequence_ids=data.sequence_ids)
    assert spearmanr(X0[:, 0], data.t).statistic < 0.985
    assert spearmanr(model.X_[:, 0], data.t).statistic > 0.99
    np.testing.assert_array_equal(model.X_[:, 1], X0[:, 1])
