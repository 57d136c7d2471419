"""The public surface of shared.ukr (the contract other packages rely on)."""

from __future__ import annotations

import inspect

import shared.ukr as ukr


def test_all_lists_exactly_the_public_names():
    public = {name for name in vars(ukr) if not name.startswith("_")}
    assert set(ukr.__all__) == public
    assert sorted(ukr.__all__) == sorted(set(ukr.__all__))


def test_contract_names():
    from shared.ukr import UKR, UKRFormatError, load, objective  # noqa: F401

    assert issubclass(ukr.UKRFormatError, ValueError)
    assert issubclass(ukr.NotFittedError, ValueError)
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
        "max_iter",
        "tol",
        "random_state",
    ):
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY
    assert list(inspect.signature(ukr.UKR.fit).parameters) == ["self", "Y", "X0", "sequence_ids"]
    obj = inspect.signature(ukr.objective).parameters
    for name in ("kernel", "leave_out", "sequence_ids", "periodic"):
        assert obj[name].kind is inspect.Parameter.KEYWORD_ONLY
    for method in ("to_dict", "from_dict", "save", "load", "to_bytes", "from_bytes"):
        assert callable(getattr(ukr.UKR, method))
