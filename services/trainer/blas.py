"""Limit the BLAS thread pool while training.

On a loaded 2-core machine OpenBLAS threads spin against each other: the paper
construction (many small L-BFGS problems) took 38 s with the default pool and
0.5 s with one thread. :func:`blas_threads` sets the pool size of every OpenBLAS
loaded in the process (numpy's and scipy's) and restores it afterwards; it is a
no-op where the library or ``/proc/self/maps`` is not available.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterator
from contextlib import contextmanager

_SET = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
        "openblas_set_num_threads64_", "openblas_set_num_threads")  # fmt: skip
_GET = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
        "openblas_get_num_threads64_", "openblas_get_num_threads")  # fmt: skip


def _libraries() -> list[tuple[object, object]]:
    import numpy  # noqa: F401 - load the libraries before looking for them
    import scipy.optimize  # noqa: F401

    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.lower()})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, s) for s in _SET if hasattr(lib, s)), None)
        getter = next((getattr(lib, s) for s in _GET if hasattr(lib, s)), None)
        if setter is not None and getter is not None:
            out.append((setter, getter))
    return out


@contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` BLAS threads (``None`` or 0: leave the pool alone)."""
    if not n:
        yield
        return
    libs = _libraries()
    previous = [int(get()) for _, get in libs]
    for setter, _ in libs:
        setter(int(n))
    try:
        yield
    finally:
        for (setter, _), old in zip(libs, previous, strict=True):
            setter(old)
