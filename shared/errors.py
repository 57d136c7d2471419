"""The project's exceptions: one root, a few kinds.

Every error the code raises on purpose derives from :class:`ManifoldsError`, so a caller
can catch "anything this system refused or failed to do" in one clause, and the kind
says what to do about it:

* :class:`InputError` - the input cannot be used (a request, a file, an argument, a
  setting); ``field`` names the offending field when there is one. Also a ``ValueError``.
* :class:`UnavailableError` - something needed did not answer or is missing (the bus, a
  service, the store, a renderer). Also a ``RuntimeError``.
* :class:`OperationError` - an operation was attempted and failed (a turn, a recording,
  a numerical blow-up, a corrupt stored array). Also a ``RuntimeError``.
* :class:`ShuttingDown` - the service is stopping; the request was abandoned.

Modules define their own subclasses of these (``DatasetError``, ``MessageError``,
``BusError``, ``StoreError`` ...); docs/architecture.md lists them.
"""

from __future__ import annotations


class ManifoldsError(Exception):
    """Root of every error the project raises on purpose."""


class InputError(ManifoldsError, ValueError):
    """Input that cannot be used; ``field`` names the offending field (or None)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class UnavailableError(ManifoldsError, RuntimeError):
    """Something needed is not there or did not answer."""


class OperationError(ManifoldsError, RuntimeError):
    """An operation that was attempted and failed; the message says why."""


class ShuttingDown(OperationError):
    """The service is stopping: the running request was abandoned."""


__all__ = ["InputError", "ManifoldsError", "OperationError", "ShuttingDown", "UnavailableError"]
