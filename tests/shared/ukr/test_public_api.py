"""The public surface of shared.ukr (the contract other packages rely on)."""

from __future__ import annotations

import inspect

import sklearn.exceptions
from sklearn.base import BaseEstimator, TransformerMixin

import shared.ukr as ukr
from shared.errors import ManifoldsError


def test_all_lists_exactly_the_public_names():
    public = {name for name in vars(ukr) if not name.startswith("_")}
    assert set(ukr.__all__) == public
    assert sorted(ukr.__all__) == sorted(set(ukr.__all__))


def test_contract_names():
    from shared.ukr import UKR, UKRFormatError, load, objective  # noqa: F401

    assert issubclass(ukr.UKRFormatError, ValueError)
    assert issubclass(ukr.NotFittedError, ValueError)
    assert issubclass(ukr.NotFittedError, sklearn.exceptions.NotFittedError)
    assert issubclass(ukr.NotFittedError, ManifoldsError)
    assert issubclass(ukr.UKR, BaseEstimator) and issubclass(ukr.UKR, TransformerMixin)
    params = inspect.signature(ukr.UKR.__init__).parameters
    for name in (
        "kernel",
        "leave_out",
        "periodic",
        "lambda_order",
        "lambda_constancy",
        "constancy_dims",
        "order_dims",
        "fixed_dims",
        "init",
        "max_iter",
        "tol",
        "random_state",
    ):
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY
    for method in (ukr.UKR.fit, ukr.UKR.fit_transform):
        fit = inspect.signature(method).parameters
        assert list(fit) == ["self", "X", "y", "X0", "sequence_ids"]
        assert fit["X0"].kind is fit["sequence_ids"].kind is inspect.Parameter.KEYWORD_ONLY
    assert list(inspect.signature(ukr.UKR.score).parameters) == ["self", "X", "y"]
    transform = inspect.signature(ukr.UKR.transform).parameters
    assert transform["return_residuals"].kind is inspect.Parameter.KEYWORD_ONLY
    obj = inspect.signature(ukr.objective).parameters
    for name in ("kernel", "leave_out", "sequence_ids", "periodic"):
        assert obj[name].kind is inspect.Parameter.KEYWORD_ONLY
    for method in ("to_dict", "from_dict", "save", "load", "to_bytes", "from_bytes"):
        assert callable(getattr(ukr.UKR, method))
