"""Helpers shared by the UKR tests: finite differences and a literal Eq. (4)."""

from __future__ import annotations

import math

import numpy as np
import pytest


def central_differences(fun, X: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of the scalar ``fun(X)`` w.r.t. every entry of ``X``."""
    grad = np.empty_like(X)
    for idx in np.ndindex(X.shape):
        Xp, Xm = X.copy(), X.copy()
        Xp[idx] += h
        Xm[idx] -= h
        grad[idx] = (fun(Xp) - fun(Xm)) / (2.0 * h)
    return grad


def bruteforce_objective(
    X, Y, *, kernel="gaussian", leave_out=1, sequence_ids=None, periodic=None, periodic_width=0.1
) -> float:
    """Eq. (3) with Eq. (4) evaluated literally, one sample and one neighbour at a time."""
    N, q = X.shape
    periodic = periodic or {}
    seq = np.zeros(N, dtype=int) if sequence_ids is None else np.asarray(sequence_ids)
    pos = np.empty(N, dtype=int)  # order of appearance within the sequence
    seen: dict[int, int] = {}
    for i in range(N):
        pos[i] = seen.get(int(seq[i]), 0)
        seen[int(seq[i])] = pos[i] + 1

    def k(xa, xb) -> float:
        d = 0.0
        for a in range(q):
            if a in periodic:
                s_p = 2.0 * math.pi * periodic_width
                d += (2.0 / s_p**2) * (
                    1.0 - math.cos(2.0 * math.pi * (xa[a] - xb[a]) / periodic[a])
                )
            else:
                d += (xa[a] - xb[a]) ** 2
        if kernel == "gaussian":
            return math.exp(-d / 2.0)
        return (1.0 - d) ** 2 if d < 1.0 else 0.0

    total = 0.0
    for m in range(N):
        excluded = {i for i in range(N) if seq[i] == seq[m] and abs(pos[i] - pos[m]) < leave_out}
        numerator = np.zeros(Y.shape[1])
        denominator = 0.0
        for i in range(N):
            if i in excluded:
                continue
            w = k(X[m], X[i])
            numerator += w * Y[i]
            denominator += w
        total += float(np.sum((Y[m] - numerator / denominator) ** 2))
    return total / N


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
