"""The UKR estimator: parameters, fit, the mapping, the projection, validation."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from scipy.stats import spearmanr

from shared.ukr import UKR, NotFittedError, constancy_penalty, objective, order_penalty
from shared.ukr import _estimator as estimator_module
from shared.ukr import _objective as objective_module
from shared.ukr._estimator import _FitProblem, _Settings
from shared.ukr._objective import _Embedding, _Problem
from shared.ukr._synthetic import toy_sequences

from .conftest import central_differences


def _smooth_map(X: np.ndarray) -> np.ndarray:
    t, r = X[:, 0], X[:, 1]
    return np.column_stack(
        [np.sin(0.5 * t), np.cos(0.4 * t), 0.3 * r, np.sin(0.3 * t + 0.2 * r), 0.1 * t * r]
    )


@pytest.fixture(scope="module")
def grid_model() -> UKR:
    """A 2-D manifold built from known latents (no training), as in the paper's stacking."""
    t, r = np.meshgrid(np.arange(0.0, 6.01, 0.5), np.arange(0.0, 3.01, 0.5))
    X = np.column_stack([t.ravel(), r.ravel()])
    return UKR(init="given", max_iter=0).fit(_smooth_map(X), X0=X)


@pytest.fixture(scope="module")
def loop_model() -> UKR:
    x = np.linspace(0.0, 1.0, 40, endpoint=False)[:, None]
    phi = 2 * np.pi * x[:, 0]
    Y = np.column_stack([np.cos(phi), np.sin(phi), 0.3 * np.cos(2 * phi)])
    return UKR(init="given", periodic={0: 1.0}, periodic_width=0.06, max_iter=0).fit(Y, X0=x)


@pytest.fixture(scope="module")
def toy():
    return toy_sequences(4, 30, 8, radii=(0.0, 1.0), warp=0.5, noise=0.02, seed=7)


def _toy_x0(toy):
    return np.column_stack([toy.tau * 8.0, toy.r * 3.0])


# -- scikit-learn conventions --------------------------------------------------------------
def test_init_only_stores_parameters():
    model = UKR(kernel="nonsense", leave_out=-3, periodic={0: -1.0})  # validated at fit
    assert model.get_params()["kernel"] == "nonsense"
    assert not hasattr(model, "X_")
    with pytest.raises(ValueError, match="kernel"):
        model.fit(np.zeros((5, 2)))


def test_get_set_params_and_repr():
    model = UKR(kernel="quartic", periodic={0: 1.0})
    params = model.get_params()
    assert params["kernel"] == "quartic" and params["periodic"] == {0: 1.0}
    assert UKR(**params).get_params() == params  # clone-able
    assert model.set_params(leave_out=3) is model and model.leave_out == 3
    assert repr(model) == "UKR(kernel='quartic', leave_out=3, periodic={0: 1.0})"
    with pytest.raises(ValueError, match="Invalid parameter 'bandwidth'"):
        model.set_params(bandwidth=2.0)


def test_not_fitted():
    model = UKR()
    calls = (
        lambda: model.transform(np.zeros((1, 3))),
        lambda: model.inverse_transform([[0.0, 0.0]]),
        lambda: model.score(np.zeros((1, 3))),
    )
    for call in calls:
        with pytest.raises(NotFittedError, match="not fitted"):
            call()
    with pytest.raises(NotFittedError):
        model.to_dict()


def test_docstring_examples_run():
    for module in (estimator_module, objective_module):
        result = doctest.testmod(module, raise_on_error=False, verbose=False)
        assert result.attempted > 0 and result.failed == 0


# -- fit ------------------------------------------------------------------------------------
def test_fit_sets_documented_attributes(toy):
    model = UKR(init="given", max_iter=30).fit(
        toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids
    )
    n, d = toy.Y.shape
    assert model.X_.shape == (n, 2) and model.Y_.shape == (n, d)
    np.testing.assert_array_equal(model.sequence_ids_, toy.sequence_ids)
    assert model.n_features_in_ == d and model.n_components_ == 2
    np.testing.assert_array_equal(model.latent_min_, model.X_.min(0))
    np.testing.assert_array_equal(model.latent_max_, model.X_.max(0))
    assert 0 < model.n_iter_ <= 30
    assert model.objective_history_.shape == (model.n_iter_ + 1,)
    assert np.all(np.diff(model.objective_history_) <= 1e-12)  # L-BFGS only descends
    assert model.objective_ == pytest.approx(model.objective_history_[-1], rel=1e-9)
    assert model.objective_ < 0.5 * model.objective_history_[0]
    assert model.cv_error_ == pytest.approx(model.objective_)  # no penalties
    expected, _ = objective(model.X_, toy.Y, sequence_ids=toy.sequence_ids)
    assert model.cv_error_ == pytest.approx(expected, rel=1e-12)
    assert model.periodic_width_ == {}


def test_second_fit_overwrites_state(toy):
    model = UKR(init="given", max_iter=5)
    model.fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    model.fit(toy.Y[:40], X0=_toy_x0(toy)[:40, :1])
    assert model.X_.shape == (40, 1) and model.sequence_ids_ is None and model.n_components_ == 1


def test_max_iter_zero_keeps_the_given_latents(toy):
    X0 = _toy_x0(toy)
    model = UKR(init="given", max_iter=0).fit(toy.Y, X0=X0)
    np.testing.assert_array_equal(model.X_, X0)
    assert model.n_iter_ == 0


def test_fixed_dims_are_not_optimised(toy):
    X0 = _toy_x0(toy)
    model = UKR(init="given", fixed_dims=(1,), max_iter=30)
    model.fit(toy.Y, X0=X0, sequence_ids=toy.sequence_ids)
    np.testing.assert_array_equal(model.X_[:, 1], X0[:, 1])
    assert not np.allclose(model.X_[:, 0], X0[:, 0])


def test_fit_is_deterministic(toy):
    a = UKR(max_iter=20).fit(toy.Y, sequence_ids=toy.sequence_ids)
    b = UKR(max_iter=20).fit(toy.Y, sequence_ids=toy.sequence_ids)
    np.testing.assert_array_equal(a.X_, b.X_)
    c = UKR(init="random", random_state=3, max_iter=5).fit(toy.Y)
    e = UKR(init="random", random_state=3, max_iter=5).fit(toy.Y)
    np.testing.assert_array_equal(c.X_, e.X_)


def test_float32_fit_reaches_a_similar_objective(toy):
    kw = dict(init="given", max_iter=40)
    a = UKR(**kw).fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    b = UKR(dtype="float32", **kw).fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    assert b.objective_ == pytest.approx(a.objective_, rel=0.05)


def test_periodic_width_is_chosen_by_cross_validation():
    data = toy_sequences(3, 30, 6, periodic=True, noise=0.02, seed=2)
    model = UKR(init="given", periodic={0: 1.0}, max_iter=0).fit(
        data.Y, X0=data.tau[:, None], sequence_ids=data.sequence_ids
    )
    w = model.periodic_width_[0]
    grid = estimator_module._WIDTH_GRID
    assert w in grid
    X0, ids = data.tau[:, None], data.sequence_ids
    errors = [
        objective(X0, data.Y, periodic={0: 1.0}, periodic_width=g, sequence_ids=ids)[0]
        for g in grid
    ]
    assert w == grid[int(np.argmin(errors))]
    fixed = UKR(init="given", periodic={0: 1.0}, periodic_width=0.2, max_iter=0)
    fixed.fit(data.Y, X0=data.tau[:, None])
    assert fixed.periodic_width_ == {0: 0.2}


@pytest.mark.parametrize("kernel", ["gaussian", "quartic"])
@pytest.mark.parametrize("periodic", [None, {0: 4.0}])
def test_total_fit_objective_gradient_with_penalties(toy, kernel, periodic):
    """R_cv + lambda_order E_order + lambda_constancy E_constancy, as L-BFGS sees it."""
    X = _toy_x0(toy)[:40] * 0.3 + 0.02 * np.random.default_rng(0).normal(size=(40, 2))
    ids = toy.sequence_ids[:40]
    est = UKR(kernel=kernel, lambda_order=0.3, lambda_constancy=0.2, periodic=periodic)
    settings = _Settings(2, periodic or {}, (0,), (1,), ())
    problem = _Problem(
        toy.Y[:40],
        kernel=kernel,
        leave_out=2,
        sequence_ids=ids,
        embedding=_Embedding(2, periodic or {}, {0: 0.1}),
    )
    total = _FitProblem(problem, ids, settings, est)
    value, grad = total(X)
    expected = (
        problem(X, with_gradient=False)
        + 0.3 * order_penalty(X, ids, periodic=periodic)[0]
        + 0.2 * constancy_penalty(X, ids, dims=(1,))[0]
    )
    assert value == pytest.approx(expected, rel=1e-12)
    fd = central_differences(lambda Z: total(Z)[0], X)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-7 * np.abs(grad).max())


def test_constancy_penalty_pulls_sequences_to_one_value(toy):
    X0 = _toy_x0(toy) + 0.3 * np.random.default_rng(1).normal(size=(len(toy.Y), 2))
    ids = toy.sequence_ids

    def spread(model):
        return sum(model.X_[ids == k, 1].std() for k in np.unique(ids))

    free = UKR(init="given", max_iter=40).fit(toy.Y, X0=X0, sequence_ids=ids)
    tied = UKR(init="given", max_iter=40, lambda_constancy=1.0)
    tied.fit(toy.Y, X0=X0, sequence_ids=ids)
    assert spread(tied) < 0.2 * spread(free)
    assert tied.objective_ > tied.cv_error_


def test_order_penalty_enforces_chronology(toy):
    X0 = _toy_x0(toy)
    X0[:, 0] += 0.8 * np.random.default_rng(2).normal(size=len(X0))  # scrambled local order
    ids = toy.sequence_ids
    model = UKR(init="given", max_iter=60, lambda_order=10.0, fixed_dims=(1,))
    model.fit(toy.Y, X0=X0, sequence_ids=ids)
    backward = order_penalty(model.X_, ids)[0]
    assert backward < 0.01 * order_penalty(X0, ids)[0]


def test_pca_initialisation_of_a_free_fit():
    data = toy_sequences(4, 40, 12, n_harmonics=1, warp=0.6, noise=0.02, seed=0)
    model = UKR(n_components=1).fit(data.Y, sequence_ids=data.sequence_ids)
    assert abs(spearmanr(model.X_[:, 0], data.t).statistic) > 0.99


# -- mapping and projection -------------------------------------------------------------------
def test_inverse_transform_is_nadaraya_watson(grid_model):
    x = np.array([[1.3, 0.7], [4.2, 2.9]])
    d = ((x[:, None, :] - grid_model.X_[None, :, :]) ** 2).sum(-1)
    w = np.exp(-d / 2.0)
    expected = (w @ grid_model.Y_) / w.sum(1, keepdims=True)
    np.testing.assert_allclose(grid_model.inverse_transform(x), expected, rtol=1e-12, atol=1e-14)
    single = grid_model.inverse_transform(x[:1])  # one point: the single-query path
    assert single.shape == (1, 5)
    np.testing.assert_allclose(single, expected[:1], rtol=1e-12, atol=1e-14)


def test_projection_recovers_points_on_the_manifold(grid_model):
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(0.5, 5.5, 50), rng.uniform(0.3, 2.7, 50)])
    Y = grid_model.inverse_transform(x)
    X_hat, residuals = grid_model.transform(Y, return_residuals=True)
    np.testing.assert_allclose(X_hat, x, atol=1e-6)
    assert residuals.max() < 1e-6  # the step tolerance is 1e-6 kernel widths
    for i in range(5):  # the single-posture path
        xi, ri = grid_model.transform(Y[i : i + 1], return_residuals=True)
        assert xi.shape == (1, 2) and ri.shape == (1,)
        np.testing.assert_allclose(xi[0], x[i], atol=1e-6)


def test_single_and_batch_projection_agree(toy):
    model = UKR(init="given", max_iter=30)
    model.fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    Yq = toy.Y + 0.03 * np.random.default_rng(4).normal(size=toy.Y.shape)
    X_batch, r_batch = model.transform(Yq, return_residuals=True)
    for i in range(0, len(Yq), 7):  # one row takes the scalar path
        xi, ri = model.transform(Yq[i : i + 1], return_residuals=True)
        np.testing.assert_allclose(xi[0], X_batch[i], atol=1e-6)
        assert ri[0] == pytest.approx(r_batch[i], rel=1e-8)


def test_plain_arrays_and_other_inputs_give_the_same_results(grid_model):
    """Finite float64 ndarrays skip scikit-learn's validation, other inputs do not."""

    class Subclass(np.ndarray):
        pass

    rng = np.random.default_rng(6)
    x = np.column_stack([rng.uniform(0.5, 5.5, 7), rng.uniform(0.3, 2.7, 7)])
    Y = grid_model.inverse_transform(x)
    expected = grid_model.transform(Y)
    for variant in (Y.tolist(), Y.view(Subclass)):
        np.testing.assert_array_equal(grid_model.transform(variant), expected)
    np.testing.assert_array_equal(grid_model.inverse_transform(x.tolist()), Y)
    assert grid_model.score(Y.tolist()) == grid_model.score(Y)


def test_fit_transform_is_fit_then_transform(toy):
    est = UKR(init="given", max_iter=10)
    Z = est.fit_transform(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    np.testing.assert_array_equal(Z, est.transform(toy.Y))
    assert Z.shape == est.X_.shape and not np.array_equal(Z, est.X_)
    # the projections reconstruct the training samples at least as well as X_ does
    at_latents = np.linalg.norm(toy.Y - est.inverse_transform(est.X_), axis=1)
    at_projections = np.linalg.norm(toy.Y - est.inverse_transform(Z), axis=1)
    assert np.all(at_projections <= at_latents + 1e-12)


def test_score_is_the_negative_mean_squared_reconstruction_error(toy):
    model = UKR(init="given", max_iter=30)
    model.fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    Yq = toy.Y + 0.03 * np.random.default_rng(7).normal(size=toy.Y.shape)
    recon = model.inverse_transform(model.transform(Yq))
    expected = -np.mean(np.sum((Yq - recon) ** 2, axis=1)) / Yq.shape[1]
    assert model.score(Yq) == pytest.approx(expected, rel=1e-9)
    assert model.score(Yq) < model.score(toy.Y) < 0  # noisy postures reconstruct worse


def test_projection_improves_on_the_best_training_reconstruction(toy):
    model = UKR(init="given", max_iter=30)
    model.fit(toy.Y, X0=_toy_x0(toy), sequence_ids=toy.sequence_ids)
    Yq = toy.Y + 0.03 * np.random.default_rng(5).normal(size=toy.Y.shape)
    X_hat, residuals = model.transform(Yq, return_residuals=True)
    F = model.inverse_transform(model.X_)
    best = np.sqrt(((Yq[:, None, :] - F[None, :, :]) ** 2).sum(-1)).min(1)
    assert np.all(residuals <= best + 1e-12)
    np.testing.assert_allclose(
        residuals, np.sqrt(((Yq - model.inverse_transform(X_hat)) ** 2).sum(1)), rtol=1e-9
    )


def test_projection_is_bounded_to_the_latent_extent(grid_model):
    far = grid_model.inverse_transform(np.array([[3.0, 1.5]])) + 50.0
    x = grid_model.transform(far)
    assert np.all(x >= grid_model.latent_min_) and np.all(x <= grid_model.latent_max_)
    beyond = grid_model.inverse_transform(np.array([[9.0, 1.5]]))  # extrapolated posture
    x = grid_model.transform(beyond)[0]
    assert x[0] == pytest.approx(grid_model.latent_max_[0])


def test_periodic_mapping_invariances(loop_model):
    x = np.array([[0.0], [0.13], [0.5], [0.97]])
    y = loop_model.inverse_transform(x)
    for k in (-2.0, 1.0, 3.0):
        np.testing.assert_allclose(loop_model.inverse_transform(x + k), y, atol=1e-12)
    assert loop_model.latent_min_[0] == 0.0 and loop_model.latent_max_[0] == 1.0


def test_periodic_projection_across_the_seam(loop_model):
    x = np.array([[0.003], [0.2], [0.61], [0.9985], [0.0]])
    X_hat, residuals = loop_model.transform(loop_model.inverse_transform(x), return_residuals=True)
    assert np.all((X_hat >= 0.0) & (X_hat < 1.0))
    circular = (X_hat - x + 0.5) % 1.0 - 0.5
    np.testing.assert_allclose(circular, 0.0, atol=1e-6)
    assert residuals.max() < 1e-6  # the step tolerance is 1e-6 kernel widths
    # the same posture whatever lap its latent was taken from
    lapped = loop_model.transform(loop_model.inverse_transform(x + 5.0))
    np.testing.assert_allclose((lapped - X_hat + 0.5) % 1.0 - 0.5, 0.0, atol=1e-9)


def test_quartic_model_maps_and_projects():
    t, r = np.meshgrid(np.arange(0.0, 4.01, 0.25), np.arange(0.0, 2.01, 0.25))
    X = np.column_stack([t.ravel(), r.ravel()])
    model = UKR(init="given", kernel="quartic", max_iter=0).fit(_smooth_map(X), X0=X)
    x = np.array([[1.1, 0.6], [2.9, 1.3]])
    np.testing.assert_allclose(model.transform(model.inverse_transform(x)), x, atol=1e-6)
    for k in range(len(x)):  # single queries keep only the samples inside the support
        xi = x[k : k + 1]
        np.testing.assert_allclose(model.transform(model.inverse_transform(xi)), xi, atol=1e-6)
        np.testing.assert_allclose(
            model.inverse_transform(xi), model.inverse_transform(x)[k : k + 1], rtol=1e-12
        )
    far = model.inverse_transform(np.array([[30.0, 1.0]]))  # no sample in the support
    nearest = np.argmin(((X - [30.0, 1.0]) ** 2).sum(1))
    np.testing.assert_allclose(far[0], model.Y_[nearest])


# -- validation -----------------------------------------------------------------------------
_GIVEN = dict(init="given")


@pytest.mark.parametrize(
    ("params", "fit_kw", "message"),
    [
        (dict(kernel="cubic"), {}, "The 'kernel' parameter of UKR must be"),
        (dict(leave_out=-1), {}, "leave_out"),
        (dict(n_components=0), {}, "n_components"),
        (dict(n_components=3, **_GIVEN), dict(X0=np.zeros((20, 2))), "n_components=3 does not"),
        (dict(periodic={5: 1.0}), {}, "'periodic' parameter of UKR refers to latent dim"),
        (dict(periodic={0: 0.0}), {}, "'periodic' parameter of UKR must be a dict"),
        (dict(periodic=[(0, 1.0)]), {}, "periodic"),
        (dict(periodic={0: 1.0}, periodic_width=-1.0), {}, "periodic_width"),
        (dict(periodic={0: 1.0}, periodic_width={1: 0.1}), {}, "periodic_width"),
        (dict(lambda_order=-1.0), {}, "lambda_order"),
        (dict(order_dims=(4,)), {}, "order_dims"),
        (dict(order_dims=(0, 0)), {}, "order_dims"),
        (dict(constancy_dims=(0,), lambda_constancy=1.0, periodic={0: 1.0}), {}, "constancy_dims"),
        (dict(fixed_dims=(1,)), {}, r"fixed_dims=\(1,\) requires init='given'"),
        (dict(fixed_dims=(7,), **_GIVEN), dict(X0=np.zeros((20, 2))), "fixed_dims"),
        (dict(order_kind="sideways"), {}, "order_kind"),
        (dict(init="isomap"), {}, "init"),
        (dict(max_iter=-5), {}, "max_iter"),
        (dict(tol=0.0), {}, "tol"),
        (dict(dtype="float16"), {}, "dtype"),
        (dict(blas_threads=0), {}, "blas_threads"),
        (dict(random_state="seed"), {}, "random_state"),
        (_GIVEN, {}, "init='given' requires the keyword argument X0"),
        ({}, dict(X0=np.zeros((20, 2))), "X0 was passed to fit but init='pca'"),
        (dict(init="random"), dict(X0=np.zeros((20, 2))), "init='random'.*init='given'"),
        (_GIVEN, dict(X0=np.zeros((19, 2))), "X0 must have 20 rows"),
        (_GIVEN, dict(X0=np.full((20, 2), np.nan)), "X0 contains NaN"),
        (_GIVEN, dict(X0=np.zeros(20)), "Expected 2D array"),
        ({}, dict(sequence_ids=np.zeros(19)), "sequence_ids"),
        ({}, dict(sequence_ids=np.full(20, 1.5)), "sequence_ids"),
    ],
)
def test_fit_rejects_bad_input(params, fit_kw, message):
    Y = np.random.default_rng(0).normal(size=(20, 4))
    with pytest.raises(ValueError, match=message):
        UKR(**params).fit(Y, **fit_kw)


def test_bad_parameters_raise_scikit_learns_error():
    from sklearn.utils._param_validation import InvalidParameterError

    Y = np.random.default_rng(0).normal(size=(20, 4))
    for params in (dict(kernel="cubic"), dict(periodic={0: -1.0}), dict(order_dims=(9,))):
        with pytest.raises(InvalidParameterError):
            UKR(**params).fit(Y)


def test_pca_initialisation_needs_enough_components():
    Y = np.random.default_rng(0).normal(size=(20, 1))
    with pytest.raises(ValueError, match=r"1 feature\(s\).*init='random'"):
        UKR(n_components=1, periodic={0: 1.0}).fit(Y)  # a periodic dim needs 2 components
    UKR(n_components=1, periodic={0: 1.0}, init="random", random_state=0, max_iter=3).fit(Y)


@pytest.mark.parametrize(
    ("Y", "message"),
    [
        (np.full((5, 4), np.nan), "Input X contains NaN"),
        (np.zeros((1, 4)), "1 sample"),
        (np.zeros((5, 4, 1)), "dim 3"),
        ([["a", "b"], ["c", "d"]], "could not convert string to float"),
    ],
)
def test_fit_rejects_bad_data(Y, message):
    with pytest.raises(ValueError, match=message):
        UKR().fit(Y)


def test_transform_and_inverse_transform_reject_bad_input(grid_model):
    cases = [
        (lambda: grid_model.transform(np.zeros(5)), "Reshape your data"),
        (
            lambda: grid_model.transform(np.zeros((3, 6))),
            "X has 6 features, but UKR is expecting 5",
        ),
        (lambda: grid_model.transform([[np.nan] * 5]), "NaN"),
        (lambda: grid_model.transform("posture"), "could not convert"),
        (lambda: grid_model.score(np.zeros((3, 4))), "X has 4 features"),
        (lambda: grid_model.inverse_transform([0.0, 1.0]), "Reshape your data"),
        (lambda: grid_model.inverse_transform([[0.0]]), "1 latent dimension.*expecting 2"),
        (lambda: grid_model.inverse_transform([[0.0, np.inf]]), "infinity"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()
