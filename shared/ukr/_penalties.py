"""Structural penalties for sequences of samples (structured UKR).

Both penalties are plain sums over the sequences (not divided by ``N``) and return
``(value, gradient)`` with the gradient of shape ``(n_samples, n_components)``.  Within
a sequence, samples are ordered by their order of appearance among the rows.
"""

from __future__ import annotations

import numpy as np

from ._objective import _Sequences
from ._validation import (
    ORDER_KIND,
    check_array,
    check_dims,
    check_periodic,
    check_sequence_ids,
    validate_parameter_constraints,
)

__all__ = ["constancy_penalty", "order_penalty"]


def _wrap(step: np.ndarray, period: float) -> np.ndarray:
    """Map a difference of a periodic coordinate into ``[-period/2, period/2)``."""
    return step - period * np.floor(step / period + 0.5)


def order_penalty(
    X,
    sequence_ids=None,
    *,
    dims=(0,),
    periodic=None,
    kind: str = "one_sided",
) -> tuple[float, np.ndarray]:
    """Chronological-order penalty on the latent positions of each sequence.

    With steps ``u_i = wrap(x_{s,i+1} - x_{s,i})`` along each dimension in ``dims``
    (``wrap`` maps periodic differences into ``[-T/2, T/2)`` and is the identity on
    regular dimensions):

    * ``kind="one_sided"``: ``E = sum_s sum_i min(0, u_i)^2``, which only penalises
      steps that go backwards in time;
    * ``kind="uniform"``: ``E = sum_s sum_i (u_i - mean_s(u))^2``, which also penalises
      uneven steps (a constant-speed prior).

    Parameters
    ----------
    X : array-like of shape (n_samples, n_components)
        Latent positions.
    sequence_ids : array-like of shape (n_samples,), default=None
        Sequence label of each sample; ``None`` means one single sequence.
    dims : sequence of int, default=(0,)
        The latent dimensions that advance with time.
    periodic : dict of {int: float}, default=None
        Periods of the periodic latent dimensions.
    kind : {"one_sided", "uniform"}, default="one_sided"
        Which penalty (see above).

    Returns
    -------
    value : float
    gradient : ndarray of shape (n_samples, n_components)
    """
    X = check_array(X, "X", ndim=2)
    ids = check_sequence_ids(sequence_ids, X.shape[0])
    q = X.shape[1]
    dims = check_dims(dims, "dims", q, "order_penalty")
    periodic = check_periodic(periodic, q, "order_penalty")
    validate_parameter_constraints({"kind": ORDER_KIND}, {"kind": kind}, "order_penalty")
    seqs = _Sequences(ids, X.shape[0])
    prev, nxt = seqs.pairs_within(1)
    grad = np.zeros_like(X)
    value = 0.0
    for a in dims:
        step = X[nxt, a] - X[prev, a]
        if a in periodic:
            step = _wrap(step, periodic[a])
        if kind == "one_sided":
            r = np.minimum(step, 0.0)
        else:
            group = seqs.group[prev]
            counts = np.bincount(group, minlength=seqs.n_groups)
            mean = np.bincount(group, weights=step, minlength=seqs.n_groups)
            r = step - (mean / np.maximum(counts, 1))[group]
        value += float(r @ r)
        # d/dstep of sum r^2 is 2 r in both cases (the deviations from the mean sum to 0)
        np.add.at(grad[:, a], nxt, 2.0 * r)
        np.add.at(grad[:, a], prev, -2.0 * r)
    return value, grad


def constancy_penalty(X, sequence_ids=None, *, dims=None) -> tuple[float, np.ndarray]:
    """Parameter-constancy penalty: ``E = sum_s sum_{i in s} ||r_i - rbar_s||^2``.

    ``r_i`` are the coordinates of sample ``i`` in ``dims`` and ``rbar_s`` their mean
    over sequence ``s``: the penalty pulls each sequence to one value of the parameter
    (e.g. the cap radius of a movement).  Periodic dimensions are not supported here.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_components)
        Latent positions.
    sequence_ids : array-like of shape (n_samples,), default=None
        Sequence label of each sample; ``None`` means one single sequence.
    dims : sequence of int, default=None
        The latent dimensions that should be constant within a sequence; ``None``
        means all of them.

    Returns
    -------
    value : float
    gradient : ndarray of shape (n_samples, n_components)
        ``2 (r_i - rbar_s)`` in ``dims``, zero elsewhere.
    """
    X = check_array(X, "X", ndim=2)
    ids = check_sequence_ids(sequence_ids, X.shape[0])
    q = X.shape[1]
    dims = tuple(range(q)) if dims is None else check_dims(dims, "dims", q, "constancy_penalty")
    seqs = _Sequences(ids, X.shape[0])
    counts = np.bincount(seqs.group, minlength=seqs.n_groups)
    grad = np.zeros_like(X)
    value = 0.0
    for a in dims:
        mean = np.bincount(seqs.group, weights=X[:, a], minlength=seqs.n_groups) / counts
        dev = X[:, a] - mean[seqs.group]
        value += float(dev @ dev)
        grad[:, a] = 2.0 * dev
    return value, grad
