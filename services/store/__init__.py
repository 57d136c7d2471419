"""The store: versioned manifolds behind a REST API (``python -m services.store``).

See docs/store.md. ``create_app()`` in :mod:`services.store.app` assembles the
FastAPI application; the data-access functions are in :mod:`services.store.crud`.
"""
