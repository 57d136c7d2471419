"""The mapping's derivatives used by the projection: Jacobian, gradient, exact Hessian."""

from __future__ import annotations

import numpy as np
import pytest

from shared.ukr._mapping import _Mapping
from shared.ukr._objective import _Embedding


@pytest.mark.parametrize("kernel", ["gaussian", "quartic"])
@pytest.mark.parametrize("periodic", [{}, {1: 3.0}])
def test_derivatives_match_central_differences(kernel, periodic):
    rng = np.random.default_rng(0)
    X = rng.uniform(0.0, 3.0, size=(40, 2))
    Y = rng.normal(size=(40, 5))
    mapping = _Mapping(
        X,
        Y,
        kernel=kernel,
        embedding=_Embedding(2, periodic, {1: 0.2}),
        latent_min=X.min(0),
        latent_max=X.max(0),
    )
    xq = rng.uniform(0.5, 2.5, size=(3, 2))
    yc = 0.5 * rng.normal(size=(3, 5))
    fc, J, r, cost, g, H = mapping.derivatives(xq, yc)
    np.testing.assert_allclose(r, fc - yc)
    np.testing.assert_allclose(cost, (r**2).sum(1))
    np.testing.assert_allclose(fc + mapping.mean, mapping.predict(xq), rtol=1e-12, atol=1e-14)
    h = 1e-6
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        fp, _, _, cp, gp, _ = mapping.derivatives(xq + e, yc)
        fm, _, _, cm, gm, _ = mapping.derivatives(xq - e, yc)
        np.testing.assert_allclose(J[:, :, a], (fp - fm) / (2 * h), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(g[:, a], (cp - cm) / (4 * h), rtol=1e-6, atol=1e-8)  # g = J^T r
        np.testing.assert_allclose(H[:, :, a], (gp - gm) / (2 * h), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(H, H.transpose(0, 2, 1), atol=1e-12)
    fc1, J1 = mapping.derivatives(xq)
    np.testing.assert_array_equal(fc1, fc)
    np.testing.assert_array_equal(J1, J)
