"""Exceptions raised by :mod:`shared.ukr`."""

from __future__ import annotations

from sklearn.exceptions import NotFittedError as _SklearnNotFittedError

from shared.errors import InputError, ManifoldsError

__all__ = ["NotFittedError", "UKRFormatError"]


class NotFittedError(_SklearnNotFittedError, ManifoldsError):
    """Raised when a method that needs a fitted model is called before ``fit``.

    A subclass of scikit-learn's :class:`sklearn.exceptions.NotFittedError` (itself a
    :class:`ValueError` and an :class:`AttributeError`), so scikit-learn's tools and
    ``except`` clauses recognise it, and of the project's root
    :class:`shared.errors.ManifoldsError`.
    """


class UKRFormatError(InputError):
    """Raised when a serialised UKR model is malformed, truncated or of an unknown version."""
