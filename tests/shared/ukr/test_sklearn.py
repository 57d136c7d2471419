"""UKR as a scikit-learn estimator: the estimator checks, Pipeline, clone, GridSearchCV."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError as SklearnNotFittedError
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils import estimator_checks
from sklearn.utils.estimator_checks import parametrize_with_checks

from shared.ukr import UKR, NotFittedError
from shared.ukr._synthetic import toy_sequences

# Small fits (N <= 150 in the checks, 20 L-BFGS iterations): the whole suite of checks
# for the three instances runs in a few seconds.
ESTIMATORS = [
    UKR(n_components=1, max_iter=20),  # PCA initialisation
    UKR(n_components=1, periodic={0: 1.0}, max_iter=20),  # a periodic dimension (PCA angle)
    UKR(n_components=2, kernel="quartic", leave_out=2, init="random", random_state=0, max_iter=20),
]

# Checks that cannot apply to this latent-variable model, with the reason.  None today:
# every check scikit-learn 1.9 yields passes.  (check_array_api_input is skipped by
# scikit-learn itself unless SCIPY_ARRAY_API=1; the array_api_support tag is False.)
EXPECTED_FAILED_CHECKS: dict[str, str] = {}


@parametrize_with_checks(
    ESTIMATORS, expected_failed_checks=lambda est: EXPECTED_FAILED_CHECKS, xfail_strict=True
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


# Checks scikit-learn runs on its own estimators but does not yield from check_estimator.
@pytest.mark.parametrize(
    "check",
    [
        estimator_checks.check_param_validation,
        estimator_checks.check_transformer_get_feature_names_out,
        estimator_checks.check_get_feature_names_out_error,
        estimator_checks.check_set_output_transform,
    ],
    ids=lambda c: c.__name__,
)
@pytest.mark.parametrize("estimator", ESTIMATORS, ids=repr)
def test_further_sklearn_checks(estimator, check):
    check(type(estimator).__name__, estimator)


@pytest.fixture(scope="module")
def toy():
    return toy_sequences(4, 30, 8, radii=(0.0, 1.0), warp=0.5, noise=0.02, seed=7)


def test_tags_are_those_of_an_unsupervised_transformer():
    from sklearn.utils import get_tags

    tags = get_tags(UKR())
    assert tags.transformer_tags is not None
    assert tags.transformer_tags.preserves_dtype == ["float64"]
    assert tags.regressor_tags is None and tags.classifier_tags is None
    assert not tags.target_tags.required and tags.requires_fit
    assert tags.input_tags.two_d_array and not tags.input_tags.sparse
    assert not tags.input_tags.allow_nan
    assert not tags.non_deterministic


def test_float32_input_gives_float64_output(toy):
    model = UKR(n_components=1, max_iter=5).fit(toy.Y.astype(np.float32))
    assert model.Y_.dtype == np.float64
    assert model.transform(toy.Y[:5].astype(np.float32)).dtype == np.float64


def test_not_fitted_error_is_scikit_learns():
    for call in (
        lambda: UKR().transform(np.zeros((1, 3))),
        lambda: UKR().get_feature_names_out(),
    ):
        with pytest.raises(NotFittedError) as info:
            call()
        assert isinstance(info.value, SklearnNotFittedError)


def test_clone_copies_the_parameters_not_the_fit(toy):
    periodic = {0: 4.0}
    est = UKR(init="given", periodic=periodic, fixed_dims=(1,), max_iter=5)
    est.fit(toy.Y, X0=np.column_stack([toy.tau * 4.0, toy.r]), sequence_ids=toy.sequence_ids)
    copy = clone(est)
    assert copy.get_params() == est.get_params()
    assert copy.periodic is not periodic  # parameters are deep-copied
    assert not hasattr(copy, "X_")
    with pytest.raises(NotFittedError):
        copy.transform(toy.Y[:1])


def test_pipeline_fit_transform_inverse_transform(toy):
    pipe = make_pipeline(StandardScaler(), UKR(n_components=1, max_iter=40))
    Z = pipe.fit_transform(toy.Y, ukr__sequence_ids=toy.sequence_ids)
    ukr = pipe[-1]
    np.testing.assert_array_equal(ukr.sequence_ids_, toy.sequence_ids)
    np.testing.assert_allclose(ukr.Y_, StandardScaler().fit_transform(toy.Y))
    assert Z.shape == (len(toy.Y), 1)
    np.testing.assert_array_equal(pipe.transform(toy.Y), Z)
    back = pipe.inverse_transform(Z)  # through the manifold, then back to the input units
    assert back.shape == toy.Y.shape
    rmse = np.sqrt(np.mean((back - toy.Y) ** 2))
    assert rmse < 0.2 * toy.Y.std()
    assert list(pipe.get_feature_names_out()) == ["ukr0"]
    assert pipe.score(toy.Y) == ukr.score(pipe[0].transform(toy.Y))


def test_pipeline_passes_a_given_initialisation(toy):
    X0 = np.column_stack([toy.tau * 8.0, toy.r * 3.0])
    pipe = make_pipeline(StandardScaler(), UKR(init="given", fixed_dims=(1,), max_iter=10))
    pipe.fit(toy.Y, ukr__X0=X0, ukr__sequence_ids=toy.sequence_ids)
    np.testing.assert_array_equal(pipe[-1].X_[:, 1], X0[:, 1])


def _structured_inputs(sequences, radius_scale):
    """Postures, sequence ids and the structured construction's initialisation: phase in
    sample order over one period, radius at its known (scaled) value."""
    Y = np.vstack([s.postures for s in sequences])
    ids = np.concatenate([np.full(len(s), s.sequence_id) for s in sequences])
    X0 = np.vstack(
        [
            np.column_stack(
                [np.arange(len(s)) / len(s), np.full(len(s), radius_scale * s.radius_cm)]
            )
            for s in sequences
        ]
    )
    return Y, ids, X0


@pytest.mark.slow
@pytest.mark.timeout(900)  # includes recording default_dataset: ~150 s CPU on this machine
def test_grid_search_selects_the_regularisation_on_held_out_sequences(default_dataset):
    """GridSearchCV over periodic_width x leave_out with sequence-aware folds.

    Measured on the default dataset (20 sequences, 777 postures for the search; one
    sequence per radius, 187 postures, held out of it): cross-validated scores
    -9.9e-4 (w=0.01, K=1, best) to -1.27e-3 (w=0.04, K=1, worst), i.e. RMS errors of
    0.031 and 0.036 rad per joint; the refit best model reconstructs the held-out
    sequences with -score = 5.5e-4 (0.023 rad, 1.3 deg RMS per joint), against a
    per-joint variance of 0.025 rad^2 of those postures.
    """
    from sklearn.model_selection import GridSearchCV, GroupKFold

    from shared.construction import default_radius_scale

    groups = default_dataset.by_radius()
    held_out = [seqs[-1] for seqs in groups.values()]
    searched = [s for seqs in groups.values() for s in seqs[:-1]]
    scale = default_radius_scale(default_dataset.radii)
    Y, ids, X0 = _structured_inputs(searched, scale)
    Y_test, _, _ = _structured_inputs(held_out, scale)

    est = UKR(  # the structured construction's set-up, with fewer iterations
        init="given",
        periodic={0: 1.0},
        fixed_dims=(1,),
        lambda_order=0.1,
        order_kind="uniform",
        max_iter=50,
    )
    grid = {"periodic_width": [0.01, 0.04], "leave_out": [1, 3]}
    search = GridSearchCV(est, grid, cv=GroupKFold(n_splits=4))
    search.fit(Y, groups=ids, X0=X0, sequence_ids=ids)  # X0 and sequence_ids are sliced

    results = search.cv_results_
    assert search.best_params_ in results["params"]
    assert search.best_params_["periodic_width"] in grid["periodic_width"]
    assert search.best_params_["leave_out"] in grid["leave_out"]
    scores = results["mean_test_score"]
    best, worst = int(np.argmax(scores)), int(np.argmin(scores))
    assert search.best_score_ == scores[best] < 0
    assert scores[best] > 0.9 * scores[worst]  # at least 10 % lower error than the worst
    folds = np.array([results[f"split{k}_test_score"] for k in range(4)])
    assert np.sum(folds[:, best] > folds[:, worst]) >= 3  # and in most folds, not one

    model = search.best_estimator_
    assert model.get_params()["periodic_width"] == search.best_params_["periodic_width"]
    assert model.n_features_in_ == Y.shape[1] and len(model.X_) == len(Y)  # refit on all 20
    error = -model.score(Y_test)
    assert error < 1e-3  # measured 5.5e-4
    assert error < 0.05 * Y_test.var(axis=0).mean()
    worst_model = clone(est).set_params(**results["params"][worst])
    worst_model.fit(Y, X0=X0, sequence_ids=ids)
    assert error < -worst_model.score(Y_test)  # the choice carries over to new sequences
