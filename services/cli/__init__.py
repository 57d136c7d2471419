"""``manifolds``: the project's one command line (``python -m services.cli``)."""

from services.cli.main import main

__all__ = ["main"]
