"""The library of manipulation-manifolds: what the services are built from (docs/architecture.md)."""

import os as _os

# Headless rendering by default. MuJoCo picks its GL backend at the first ``import
# mujoco``, and every module that imports it is inside this package or imports it
# first (services/__init__.py), so this is the one place the default is set.
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"
