"""The applications of manipulation-manifolds: one folder per service (docs/architecture.md)."""

import shared  # noqa: F401 - sets the headless GL default before any service imports mujoco
