"""Small helpers with no better home."""

from __future__ import annotations

import importlib.util


def module_exists(name: str) -> bool:
    """True if ``name`` can be imported (without importing it, except its parents)."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False
