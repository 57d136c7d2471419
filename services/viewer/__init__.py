"""The live viewer: the simulated hand and its joint and progress plots in a browser, from
the bus (``python -m services.viewer``, ``manifolds view``; docs/viewer.md)."""
