"""Trainer: builds Manipulation Manifolds from demonstrations (docs/trainer.md).

``construction`` (the paper's and the structured method), ``evaluation`` and
``figures`` are plain numpy/matplotlib code; ``__main__`` is the thin Zenoh
service and ``cli`` the ``manifolds train`` command.
"""
