"""UKR at scale: column blocks and tiles give the dense result; memory stays bounded.

Every path of ``_Problem`` (``"dense"``, ``"blocked"``, ``"tiles"``) is compared with the
dense one on small problems, with block and cell sizes small enough that the blocks and
tiles really split the columns and leave rows out.  The estimator-level tests lower the
size above which ``method="auto"`` leaves the dense path, so that whole fits, the
mapping and the projection run through the scale paths in a fraction of a second.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from shared.ukr import UKR, objective
from shared.ukr import _mapping as mapping_module
from shared.ukr import _objective as objective_module
from shared.ukr._objective import _Embedding, _Problem
from shared.ukr._synthetic import toy_sequences

KERNELS = ("gaussian", "quartic")


def _spread_problem(rng, n_seq=6, n_per=15, spread=6.0, periodic=False):
    """Parallel noisy paths, spread so that the kernel reaches only part of the samples."""
    t = np.tile(np.linspace(0.0, 2.4, n_per), n_seq) * spread
    s = np.repeat(np.arange(n_seq), n_per)
    X = np.column_stack([t, 0.35 * s * spread]) + 0.05 * rng.normal(size=(n_seq * n_per, 2))
    if periodic:
        X[:, 1] = np.mod(X[:, 1], 3.0)
    Y = np.column_stack(
        [np.sin(0.3 * X[:, 0]), np.cos(0.5 * X[:, 1]), 0.1 * X[:, 0] * X[:, 1], np.sin(X[:, 1])]
    )
    return X, Y + 0.05 * rng.normal(size=Y.shape), s


def _problem(Y, s, kernel, leave_out, periodic, method, dtype=np.float64, **kw):
    return _Problem(
        Y,
        kernel=kernel,
        leave_out=leave_out,
        sequence_ids=s,
        embedding=_Embedding(2, periodic, {d: 0.15 for d in periodic}),
        dtype=dtype,
        method=method,
        **kw,
    )


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("leave_out", [0, 1, 3])
@pytest.mark.parametrize("periodic", [{}, {1: 3.0}])
@pytest.mark.parametrize("spread", [1.0, 6.0])
def test_blocks_and_tiles_equal_dense(rng, kernel, leave_out, periodic, spread):
    X, Y, s = _spread_problem(rng, spread=spread, periodic=bool(periodic))
    v0, g0 = _problem(Y, s, kernel, leave_out, periodic, "dense")(X)
    scale = max(np.abs(g0).max(), v0)  # isolated quartic samples: gradient ~ 0
    for method, kw in (
        ("blocked", {"block_size": 7}),
        ("tiles", {"block_size": 7}),  # cells grown to the default occupancy
        ("tiles", {"block_size": 5, "cell_size": 0.4}),  # many small tiles
    ):
        problem = _problem(Y, s, kernel, leave_out, periodic, method, **kw)
        v, g = problem(X)
        assert problem.last_method == method
        assert v == pytest.approx(v0, rel=1e-12)
        np.testing.assert_allclose(g, g0, rtol=1e-9, atol=1e-12 * scale)
        assert problem(X, with_gradient=False) == pytest.approx(v0, rel=1e-12)
    if spread > 1.0:  # the tiles left entries out: some (Gaussian), most (quartic)
        assert problem.last_fill < (0.9 if kernel == "gaussian" else 0.1)


@pytest.mark.parametrize("kernel", KERNELS)
def test_blocked_float32_equals_dense_float32(rng, kernel):
    X, Y, s = _spread_problem(rng, spread=1.0)
    v0, g0 = _problem(Y, s, kernel, 2, {}, "dense", dtype=np.float32)(X)
    v, g = _problem(Y, s, kernel, 2, {}, "blocked", dtype=np.float32, block_size=8)(X)
    assert v == pytest.approx(v0, rel=1e-6)
    np.testing.assert_allclose(g, g0, rtol=1e-4, atol=1e-6 * np.abs(g0).max())


@pytest.mark.parametrize("kernel", KERNELS)
def test_tiles_recompute_isolated_columns_against_all_rows(rng, kernel):
    """Samples out of every kernel's reach: the Gaussian column below the tile floor is
    recomputed exactly; the quartic one falls back to the nearest sample, as dense does."""
    X, Y, s = _spread_problem(rng, spread=3.0)
    X[:3] += np.array([[40.0, 0.0], [0.0, 45.0], [-50.0, -50.0]])  # degenerate in dense too
    X[3] += np.array([-12.0, -12.0])  # ~16 from the rest: weights ~exp(-128), beyond tiles
    dense = _problem(Y, s, kernel, 1, {}, "dense")
    tiles = _problem(Y, s, kernel, 1, {}, "tiles", block_size=6, cell_size=0.5)
    v0, g0 = dense(X)
    v, g = tiles(X)
    assert v == pytest.approx(v0, rel=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-9, atol=1e-12 * np.abs(g0).max())


def test_auto_uses_dense_up_to_the_threshold_and_bounded_memory_above(monkeypatch):
    data = toy_sequences(100, 40, 24, radii=np.linspace(1.5, 3.5, 100), seed=3)  # N = 4000
    X = np.column_stack([60.0 * data.tau, 30.0 * (data.r - 1.5)])
    kw = dict(kernel="gaussian", leave_out=1, sequence_ids=data.sequence_ids)
    small = _Problem(data.Y[:400], embedding=_Embedding(2, {}, {}), **{**kw, "sequence_ids": None})
    small(X[:400])
    assert small.last_method == "dense"
    problem = _Problem(data.Y, embedding=_Embedding(2, {}, {}), **kw)
    tracemalloc.start()
    try:
        value, grad = problem(X)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert problem.last_method == "tiles"
    assert peak < 100 * 2**20  # dense: two 4000 x 4000 float64 buffers, 256 MB
    # A compact configuration (every pair within reach) falls back to column blocks.
    blocked = _Problem(data.Y, embedding=_Embedding(2, {}, {}), **kw)
    blocked(0.05 * X, with_gradient=False)
    assert blocked.last_method == "blocked"
    assert np.isfinite(value) and np.isfinite(grad).all()


def test_public_objective_above_the_threshold_equals_dense(rng, monkeypatch):
    X, Y, s = _spread_problem(rng, spread=4.0)
    kw = dict(kernel="gaussian", leave_out=2, sequence_ids=s, periodic={1: 3.0})
    v0, g0 = objective(X, Y, **kw)
    monkeypatch.setattr(objective_module, "_DENSE_MAX_N", 10)
    v, g = objective(X, Y, **kw)
    assert v == pytest.approx(v0, rel=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-9, atol=1e-12 * np.abs(g0).max())


# -- the estimator through the scale paths --------------------------------------------------
@pytest.fixture(scope="module")
def data():
    return toy_sequences(8, 25, 6, radii=(0.0, 0.5, 1.0, 1.5), warp=0.4, noise=0.02, seed=5)


CONFIGS = {
    "pca": dict(max_iter=25),
    "quartic-given": dict(kernel="quartic", init="given", leave_out=2, max_iter=25),
    "periodic-fixed": dict(
        init="given", periodic={0: 8.0}, fixed_dims=(1,), lambda_order=0.01, max_iter=25
    ),
    "periodic-width-search": dict(init="pca", periodic={0: 1.0}, leave_out=3, max_iter=15),
}


def _fit(data, params):
    X0 = np.column_stack([8.0 * data.tau, 4.0 * data.r])
    kw = {"X0": X0} if params.get("init") == "given" else {}
    return UKR(**params).fit(data.Y, sequence_ids=data.sequence_ids, **kw)


def _cv_error(model, data):
    return objective(
        model.X_,
        data.Y,
        kernel=model.kernel,
        leave_out=model.leave_out,
        sequence_ids=data.sequence_ids,
        periodic=model.periodic,
        periodic_width=model.periodic_width_ or 0.1,
    )[0]


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_fit_through_scale_paths_equals_dense(data, name, monkeypatch):
    params = CONFIGS[name]
    dense = _fit(data, params)
    dense_max_n = objective_module._DENSE_MAX_N
    monkeypatch.setattr(objective_module, "_DENSE_MAX_N", 10)  # fit runs tiles / blocks
    monkeypatch.setattr(objective_module, "_BLOCK_BYTES", 200 * 8 * 16)  # 16 columns
    monkeypatch.setattr(objective_module, "_MIN_BLOCK", 1)
    scaled = _fit(data, params)
    at_scaled = _cv_error(scaled, data)

    # The gradients differ by rounding (~1e-15 relative); L-BFGS carries that into the
    # latents, here at most ~1e-8 of their extent after 25 iterations.
    assert scaled.n_iter_ == dense.n_iter_
    assert scaled.periodic_width_ == dense.periodic_width_
    extent = np.abs(dense.X_).max()
    np.testing.assert_allclose(scaled.X_, dense.X_, rtol=0, atol=1e-6 * extent)
    assert scaled.objective_ == pytest.approx(dense.objective_, rel=1e-7)
    assert scaled.cv_error_ == pytest.approx(dense.cv_error_, rel=1e-7)
    # At the same latents: the same error to rounding.
    monkeypatch.setattr(objective_module, "_DENSE_MAX_N", dense_max_n)
    assert at_scaled == pytest.approx(scaled.cv_error_, rel=1e-12)
    assert at_scaled == pytest.approx(_cv_error(scaled, data), rel=1e-12)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("periodic", [None, {0: 10.0}])
def test_projection_and_mapping_in_chunks_equal_one_batch(data, kernel, periodic, monkeypatch):
    X0 = np.column_stack([8.0 * data.tau, 3.0 * data.r])
    model = UKR(kernel=kernel, init="given", periodic=periodic, periodic_width=0.1, max_iter=0)
    model.fit(data.Y, X0=X0, sequence_ids=data.sequence_ids)
    Yq = data.Y + 0.01 * np.random.default_rng(9).normal(size=data.Y.shape)
    Xq = X0 + 0.3
    x0, r0 = model.transform(Yq, return_residuals=True)
    f0 = model.inverse_transform(Xq)
    monkeypatch.setattr(mapping_module, "_CHUNK", 16)
    x, r = model.transform(Yq, return_residuals=True)
    np.testing.assert_allclose(model.inverse_transform(Xq), f0, rtol=1e-12, atol=1e-14)
    # The same projections, but for rare postures near two close minima (the quartic's
    # Hessian jumps at the support's edge): a difference in the last bit (BLAS kernels
    # differ with the number of postures still iterating) can end the iteration in the
    # other one, as it can between the single-posture and the batch path.
    same = np.abs(x - x0).max(axis=1) < 1e-8
    assert same.mean() >= 0.97
    np.testing.assert_allclose(r[same], r0[same], rtol=1e-10)
