"""Limit the OpenBLAS thread pool for the duration of a call (no dependency).

Why: on a small machine shared with other busy processes (2 cores here), OpenBLAS'
worker threads wait for each other whenever one of them is descheduled, and their
busy-waiting takes CPU from everything else.  With ``N ~ 1000`` the UKR's matrices
are too small to gain much from a second thread even on an idle machine, while
under contention one thread was measured 3-8x faster (see ``docs/ukr.md``).

How: the OpenBLAS libraries loaded in the process (numpy's and scipy's wheels ship
their own) are found in ``/proc/self/maps`` and driven through their exported
``*openblas_{get,set}_num_threads*`` functions, as ``threadpoolctl`` does.  The
setting is process-wide (OpenBLAS has no per-thread count), so nested and concurrent
users are reference-counted: the first to enter sets the limit, the last to leave
restores the previous counts.  Where no OpenBLAS is found (another platform or BLAS
vendor) this is a no-op.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_SUFFIXES = ("64_", "", "_64")
_PREFIXES = ("scipy_openblas", "openblas")

_lock = threading.Lock()
_depth = 0
_saved: list[tuple[object, int]] = []
_libraries: list[tuple[object, object]] | None = None


def _find_libraries() -> list[tuple[object, object]]:
    found = []
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower()})
    except OSError:
        return found
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in _PREFIXES:
            for suffix in _SUFFIXES:
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                set_ = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and set_ is not None:
                    get.restype = ctypes.c_int
                    set_.argtypes = [ctypes.c_int]
                    found.append((get, set_))
                    break
            else:
                continue
            break
    return found


@contextmanager
def limit_blas_threads(n: int | None) -> Iterator[None]:
    """Run the body with at most ``n`` OpenBLAS threads; ``None`` changes nothing."""
    global _depth, _libraries
    if n is None:
        yield
        return
    with _lock:
        if _libraries is None:
            _libraries = _find_libraries()
        if _depth == 0:
            _saved[:] = [(set_, get()) for get, set_ in _libraries]
            for set_, before in _saved:
                if before > n:
                    set_(n)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for set_, before in _saved:
                    set_(before)
                _saved.clear()
