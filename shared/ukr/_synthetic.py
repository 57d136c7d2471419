"""Synthetic sequence data with a known latent structure (for tests and benchmarks).

Not part of the public API.  A smooth random curve (or closed loop) in ``n_features``
dimensions, bent and shifted by a second parameter (a "radius"), sampled as sequences
that each run once through the curve with their own random time warp, plus noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ToySequences:
    """Samples ``Y`` with their true phase ``t`` in [0, 1], radius ``r`` and labels."""

    Y: np.ndarray  # (N, D)
    t: np.ndarray  # (N,) true phase of each sample, in [0, 1)
    r: np.ndarray  # (N,) radius of each sample's sequence
    tau: np.ndarray  # (N,) equidistant position within the sequence, in [0, 1]
    sequence_ids: np.ndarray  # (N,)


def toy_sequences(
    n_sequences: int = 5,
    n_per_sequence: int = 40,
    n_features: int = 24,
    *,
    radii=(0.0,),
    periodic: bool = False,
    warp: float = 0.5,
    jitter: float = 0.0,
    noise: float = 0.02,
    n_harmonics: int = 3,
    seed: int = 0,
) -> ToySequences:
    """Generate ``n_sequences`` sequences per radius (sequences cycle through ``radii``).

    The time warp of a sequence is ``t = tau + a sin(2 pi tau) / (2 pi)`` with
    ``a`` uniform in ``[-warp, warp]`` (monotone for ``warp < 1`` and fixing both ends),
    so equidistant ``tau`` is a wrong but order-preserving guess of ``t``.  With
    ``jitter > 0`` (non-periodic only) a sequence covers ``[t0, t1]`` with ``t0`` and
    ``1 - t1`` uniform in ``[0, jitter]`` (demonstrations that start and stop at slightly
    different phases).
    """
    rng = np.random.default_rng(seed)
    k = np.arange(1, n_harmonics + 1)
    freq = 2.0 * np.pi * k if periodic else np.pi * k
    coef = rng.normal(size=(2, n_harmonics, n_features)) / k[None, :, None]
    bend = rng.normal(size=(2, n_harmonics, n_features)) / k[None, :, None]
    shift = rng.normal(size=n_features)
    radii = np.asarray(radii, dtype=np.float64)
    Ys, ts, rs, taus, ids = [], [], [], [], []
    for s in range(n_sequences):
        r = radii[s % len(radii)]
        tau = np.linspace(0.0, 1.0, n_per_sequence, endpoint=not periodic)
        a = rng.uniform(-warp, warp)
        t = tau + a * np.sin(2.0 * np.pi * tau) / (2.0 * np.pi)
        if jitter and not periodic:
            t0, t1 = rng.uniform(0.0, jitter), 1.0 - rng.uniform(0.0, jitter)
            t = t0 + (t1 - t0) * t
        c, sn = np.cos(np.outer(t, freq)), np.sin(np.outer(t, freq))
        base = c @ coef[0] + sn @ coef[1]
        bent = c @ bend[0] + sn @ bend[1]
        Y = base + 0.3 * r * bent + r * shift
        Ys.append(Y + noise * rng.normal(size=Y.shape))
        ts.append(np.mod(t, 1.0) if periodic else t)
        rs.append(np.full(n_per_sequence, r))
        taus.append(tau)
        ids.append(np.full(n_per_sequence, s))
    return ToySequences(
        Y=np.vstack(Ys),
        t=np.concatenate(ts),
        r=np.concatenate(rs),
        tau=np.concatenate(taus),
        sequence_ids=np.concatenate(ids),
    )
