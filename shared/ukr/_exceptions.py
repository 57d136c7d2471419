"""Exceptions raised by :mod:`shared.ukr`."""

from __future__ import annotations

from shared.errors import InputError

__all__ = ["NotFittedError", "UKRFormatError"]


class NotFittedError(ValueError, AttributeError):
    """Raised when a method that needs a fitted model is called before ``fit``.

    Subclasses both :class:`ValueError` and :class:`AttributeError`, like
    scikit-learn's exception of the same name.
    """


class UKRFormatError(InputError):
    """Raised when a serialised UKR model is malformed, truncated or of an unknown version."""
