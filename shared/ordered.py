"""UKR training whose latent time keeps the sample order of every sequence.

The paper's construction trains plain UKR (Eq. (3), leave-one-out) on the
latent parameters it initialised in sample order (Fig. 2a) or by projection
(Fig. 2b/c). Nothing in that objective rewards order: on recorded cycles the
fingers rest on the cap for about a third of the cycle, those postures differ
by less than the tremor, and unconstrained training shuffles them freely (on
the default dataset only 1 of 25 sequences stayed monotonic). Fig. 2a draws
the "possible displacements due to the UKR optimisation" between a sample's
neighbours; this module makes that a guarantee without adding a term to the
objective: the optimiser works on each sequence's start and the logarithm-like
sizes of its steps,

    x_{s,0} = a_s,    x_{s,i} = a_s + sum_{k<i} softplus(v_{s,k}),

so every step is positive whatever the optimiser does, and the objective is
the paper's UKR error unchanged (its gradient reaches ``a`` and ``v`` by the
chain rule). No penalty, no periodicity, no radius coupling: those stay the
structured method's.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import isotonic_regression, minimize

from shared.ukr import UKR, objective

#: smallest step of the monotone initialisation, as a fraction of the mean step
MIN_STEP_FRACTION = 1e-2


def _softplus(v: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, v)


def _softplus_inverse(s: np.ndarray) -> np.ndarray:
    # log(exp(s) - 1), stable for small and large s
    return s + np.log(-np.expm1(-s))


def monotone_initialisation(x: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The strictly increasing sequence closest to ``x`` (n,) within each sequence.

    Pointwise projections of a new sequence (Fig. 2b/c) can step back where
    postures repeat; isotonic regression gives the nearest non-decreasing
    times (least squares) and ties are then spread by a small minimum step.
    """
    out = np.empty_like(x, dtype=np.float64)
    for s in np.unique(ids):  # a few dozen sequences: the loop is over sequences
        rows = np.flatnonzero(ids == s)
        iso = isotonic_regression(x[rows]).x
        if len(rows) < 2:
            out[rows] = iso
            continue
        steps = np.diff(iso)
        floor = MIN_STEP_FRACTION * max(float(iso[-1] - iso[0]), 1e-9) / (len(rows) - 1)
        out[rows] = iso[0] + np.concatenate([[0.0], np.cumsum(np.maximum(steps, floor))])
    return out


class _OrderedParams:
    """Maps (a, v) <-> X (n, 1) for rows grouped by sequence, in row order."""

    def __init__(self, ids: np.ndarray) -> None:
        n = len(ids)
        self.n = n
        self.order = np.argsort(ids, kind="stable")  # rows by sequence, order kept
        sorted_ids = ids[self.order]
        self.first = np.r_[True, sorted_ids[1:] != sorted_ids[:-1]]  # a sequence starts
        self.seq_index = np.cumsum(self.first) - 1  # sequence number of each sorted row
        self.n_seq = int(self.first.sum())
        self.step_rows = np.flatnonzero(~self.first)  # rows that carry a step v
        self.start_rows = np.flatnonzero(self.first)
        self.ends = np.r_[self.start_rows[1:], n]  # exclusive end of each sequence

    def split(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return theta[: self.n_seq], theta[self.n_seq :]

    def to_x(self, theta: np.ndarray) -> np.ndarray:
        a, v = self.split(theta)
        steps = np.zeros(self.n)
        steps[self.step_rows] = _softplus(v)
        c = np.cumsum(steps)
        xs = a[self.seq_index] + c - c[self.start_rows][self.seq_index]
        x = np.empty(self.n)
        x[self.order] = xs
        return x

    def from_x(self, x: np.ndarray) -> np.ndarray:
        xs = x[self.order]
        steps = np.diff(xs)[self.step_rows - 1]
        return np.concatenate([xs[self.start_rows], _softplus_inverse(steps)])

    def gradient(self, theta: np.ndarray, grad_x: np.ndarray) -> np.ndarray:
        _, v = self.split(theta)
        gs = grad_x[self.order]
        # suffix sums of the gradient within each sequence: how much moving row r
        # (and every later row of its sequence) changes the error
        total = np.cumsum(gs[::-1])[::-1]
        after_end = np.r_[total, 0.0][self.ends][self.seq_index]
        suffix = total - after_end
        grad_a = suffix[self.start_rows]
        grad_v = suffix[self.step_rows] / (1.0 + np.exp(-v))  # d softplus / dv = sigmoid
        return np.concatenate([grad_a, grad_v])


class _Squash:
    """x = lo + (hi - lo) sigmoid(z): keeps latent time inside an interval, monotone in z."""

    def __init__(self, bounds: tuple[float, float] | None) -> None:
        self.bounds = bounds

    def to_x(self, z: np.ndarray) -> np.ndarray:
        if self.bounds is None:
            return z
        lo, hi = self.bounds
        return lo + (hi - lo) * _sigmoid(z)

    def from_x(self, x: np.ndarray) -> np.ndarray:
        if self.bounds is None:
            return x
        lo, hi = self.bounds
        u = np.clip((x - lo) / (hi - lo), 1e-6, 1 - 1e-6)
        return np.log(u) - np.log1p(-u)

    def chain(self, z: np.ndarray, grad_x: np.ndarray) -> np.ndarray:
        if self.bounds is None:
            return grad_x
        lo, hi = self.bounds
        s = _sigmoid(z)
        return grad_x * (hi - lo) * s * (1.0 - s)


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def fit_order_preserving(
    Y: np.ndarray,
    X0: np.ndarray,
    ids: np.ndarray,
    *,
    bounds: tuple[float, float] | None = None,
    kernel: str = "gaussian",
    leave_out: int = 1,
    max_iter: int = 100,
    tol: float = 1e-6,
) -> UKR:
    """Train a 1-D UKR on ``Y`` from ``X0`` (n, 1) keeping time increasing along each sequence.

    ``X0`` need not be monotonic (it is made so by :func:`monotone_initialisation`).
    With ``bounds`` every latent stays strictly inside ``(lo, hi)`` (a fixed latent
    interval: without it, leave-one-out training keeps spreading the latents apart,
    each radius by a different amount, which undoes the synchronisation of Fig. 2c).
    Returns a fitted :class:`~shared.ukr.UKR` whose ``X_`` are the trained positions.
    """
    Y = np.asarray(Y, dtype=np.float64)
    ids = np.asarray(ids)
    params = _OrderedParams(ids)
    squash = _Squash(bounds)
    x0 = np.asarray(X0, dtype=np.float64)[:, 0]
    if bounds is not None:
        lo, hi = bounds
        margin = 0.02 * (hi - lo)  # room for the minimum steps (<= 1 %)
        x0 = np.clip(x0, lo + margin, hi - margin)
    x0 = monotone_initialisation(x0, ids)
    theta0 = params.from_x(squash.from_x(x0))

    def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
        z = params.to_x(theta)
        x = squash.to_x(z)
        value, grad = objective(x[:, None], Y, kernel=kernel, leave_out=leave_out, sequence_ids=ids)
        return float(value), params.gradient(theta, squash.chain(z, grad[:, 0]))

    if max_iter > 0:
        res = minimize(
            fun, theta0, jac=True, method="L-BFGS-B", options={"maxiter": max_iter, "gtol": tol}
        )
        theta = res.x
    else:
        theta = theta0
    X = squash.to_x(params.to_x(theta))[:, None]
    # wrap the trained positions in an estimator (no further training)
    model = UKR(kernel=kernel, leave_out=leave_out, init="given", max_iter=0)
    return model.fit(Y, X0=X, sequence_ids=ids)
