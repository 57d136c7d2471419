"""Small helpers with no better home."""

from __future__ import annotations

import importlib.util
import math
import os
import tempfile
from collections.abc import MutableMapping
from pathlib import Path
from typing import Any

from shared.errors import InputError


def module_exists(name: str) -> bool:
    """True if ``name`` can be imported (without importing it, except its parents)."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def share_bytecode_cache(env: MutableMapping[str, str], prefix: str | os.PathLike[str]) -> bool:
    """Under ``PYTHONDONTWRITEBYTECODE`` nothing is compiled once and kept: every child
    process compiles numpy, SciPy, MuJoCo, Zenoh, FastAPI and this project anew (2-3 s of
    CPU each). Make the Python children started with ``env`` share one bytecode cache at
    ``prefix`` instead, outside the sources and the venv, which stay as the setting wants
    them. True if ``env`` was changed; an environment that keeps bytecode is left alone."""
    if not env.get("PYTHONDONTWRITEBYTECODE"):
        return False
    del env["PYTHONDONTWRITEBYTECODE"]
    env["PYTHONPYCACHEPREFIX"] = str(prefix)
    return True


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temp file in the same folder, fsync, rename.

    A reader sees the old file or the new one, never a half-written one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def positive_float(value: Any, name: str, error: type[InputError] = InputError) -> float:
    """``value`` as a positive finite float, or ``error`` naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}", name) from None
    if not (math.isfinite(v) and v > 0):
        raise error(f"{name} must be a positive finite number, got {value!r}", name)
    return v


def rss_mb(pid: int | str = "self", field: str = "VmRSS") -> float:
    """Resident set size of process ``pid`` (default: this one) [MiB], from
    ``/proc/<pid>/status`` (Linux); ``field="VmHWM"``: its peak. RuntimeError if it has
    none (a zombie). (The peak of ``getrusage``'s ``ru_maxrss`` survives ``exec``: a
    child spawned by a big process starts with its parent's size as its "peak".)"""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {field} for pid {pid}")
