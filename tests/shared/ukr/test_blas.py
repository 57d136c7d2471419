"""The BLAS thread limiter restores what it changed, also when nested or on errors."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from shared.ukr import UKR, _blas, limit_blas_threads


def _counts() -> list[int]:
    return [get() for get, _ in _blas._find_libraries()]


def test_found_the_openblas_libraries():
    assert _counts()  # numpy's wheel ships OpenBLAS; on another BLAS this would be a no-op


def test_limits_and_restores():
    before = _counts()
    with limit_blas_threads(1):
        assert all(c == 1 for c in _counts())
        with limit_blas_threads(1):  # nested
            assert all(c == 1 for c in _counts())
        assert all(c == 1 for c in _counts())
    assert _counts() == before


def test_restores_after_an_exception():
    before = _counts()
    with pytest.raises(RuntimeError), limit_blas_threads(1):
        raise RuntimeError("boom")
    assert _counts() == before


def test_none_changes_nothing():
    before = _counts()
    with limit_blas_threads(None):
        assert _counts() == before


def test_estimator_restores_the_thread_count():
    before = _counts()
    Y = np.random.default_rng(0).normal(size=(30, 3))
    model = UKR(n_components=1, max_iter=3).fit(Y)
    model.transform(Y[:1])
    model.transform(Y)
    model.inverse_transform(model.X_)
    model.score(Y)
    assert _counts() == before


def test_concurrent_users():
    before = _counts()
    errors = []

    def work():
        try:
            for _ in range(50):
                with limit_blas_threads(1):
                    np.ones((8, 8)) @ np.ones((8, 8))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert _counts() == before
