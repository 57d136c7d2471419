"""Synthetic cap-turning-like demonstrations, for tests and benchmarks without physics.

The movement is a smooth, nearly periodic cycle in the 24-D joint space whose
amplitude and offset depend smoothly on the cap radius (fingers open wider for
larger caps). Each sequence differs from the ideal cycle like a human
demonstration would:

* a per-sequence **time warp** (samples are not equidistant in phase),
* a small **phase offset** of the start,
* it **stops short** of closing the cycle (covers 88-96 % of it) and **drifts**
  a little, so its last posture is not its first one (the border jump of the
  paper's construction is real),
* joint **noise** (default 0.5 deg),
* optionally a **hold** (``hold=(0.35, 0.6)``): the movement almost stops for that
  part of the samples, like the squeeze-and-twist of a physics recording.

Everything is seeded: ``make_dataset(seed=s)`` is the same on every machine.

Example:
    >>> ds = make_dataset(sequences_per_radius=2, seed=1)
    >>> ds.radii
    [1.5, 2.0, 2.5, 3.0, 3.5]
    >>> ds.sequences[0].postures.shape[1]
    24

``python -m shared.synthetic PATH`` writes the default-like dataset
(5 radii x 5 sequences of 30-45 postures) to ``PATH``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence as SequenceABC

import numpy as np

from shared.dataset import Dataset, Demonstration
from shared.hand_model import JOINT_RANGES, N_JOINTS
from shared.tasks.cap_turning import DEFAULT_RADII_CM

DEFAULT_RADII: tuple[float, ...] = DEFAULT_RADII_CM
RADIUS_REF_CM = 2.5
HARMONICS = 3
CYCLE_SEED = 20080922  # fixes the shape of the ideal cycle (not the per-sequence variation)


def _cycle_coefficients() -> dict[str, np.ndarray]:
    """Fourier coefficients of the ideal cycle, fixed once (independent of the dataset seed)."""
    rng = np.random.default_rng(CYCLE_SEED)
    lo, hi = JOINT_RANGES[:, 0], JOINT_RANGES[:, 1]
    span = hi - lo
    centre = lo + span * rng.uniform(0.35, 0.65, N_JOINTS)
    # Amplitude decays with the harmonic so the cycle is smooth; the first harmonic dominates.
    decay = np.array([1.0, 0.45, 0.2])[:HARMONICS]
    amp = 0.16 * span[:, None] * decay[None, :] * rng.uniform(0.5, 1.0, (N_JOINTS, HARMONICS))
    phase = rng.uniform(0, 2 * np.pi, (N_JOINTS, HARMONICS))
    # Radius dependence: offset [rad/cm] (opening with the radius) and relative amplitude change.
    offset_per_cm = -0.06 * span * rng.uniform(0.3, 1.0, N_JOINTS)
    amp_per_cm = rng.uniform(-0.25, 0.25, (N_JOINTS, HARMONICS))
    return {
        "centre": centre,
        "amp": amp,
        "phase": phase,
        "offset_per_cm": offset_per_cm,
        "amp_per_cm": amp_per_cm,
    }


_COEF = _cycle_coefficients()


def ideal_posture(phase: np.ndarray | float, radius_cm: np.ndarray | float) -> np.ndarray:
    """The noiseless cycle: postures (..., 24) [rad] at ``phase`` (period 1) and radius [cm]."""
    phase = np.asarray(phase, dtype=np.float64)[..., None, None]
    dr = (np.asarray(radius_cm, dtype=np.float64) - RADIUS_REF_CM)[..., None, None]
    k = np.arange(1, HARMONICS + 1)[None, :]
    amp = _COEF["amp"] * (1.0 + _COEF["amp_per_cm"] * dr)
    waves = amp * np.cos(2 * np.pi * k * phase + _COEF["phase"] + 0.15 * dr)
    return _COEF["centre"] + _COEF["offset_per_cm"] * dr[..., 0] + waves.sum(axis=-1)


def make_sequence(
    sequence_id: int,
    radius_cm: float,
    rng: np.random.Generator,
    *,
    n: int | None = None,
    noise_deg: float = 0.5,
    coverage: tuple[float, float] = (0.88, 0.96),
    phase_offset: float = 0.01,
    warp: float = 0.3,
    drift_deg: float = 0.5,
    duration_s: float = 2.2,
    hold: tuple[float, float] | None = None,
) -> tuple[Demonstration, np.ndarray]:
    """One demonstration and its true phases (n,) (for tests).

    ``hold=(t0, t1)``: between these fractions of the samples the movement almost stops
    (phase speed 3 %), like the squeeze-and-twist of a recorded demonstration.
    """
    n = int(rng.integers(30, 46)) if n is None else int(n)
    t = np.linspace(0.0, 1.0, n)
    a = rng.uniform(-warp, warp)
    b = rng.uniform(-warp / 2, warp / 2)
    # Monotone warp with w(0) = 0, w(1) = 1: w'(t) = 1 + a cos(2 pi t) + b cos(4 pi t) > 0.
    w = t + a * np.sin(2 * np.pi * t) / (2 * np.pi) + b * np.sin(4 * np.pi * t) / (4 * np.pi)
    if hold is not None:
        speed = np.where((t >= hold[0]) & (t <= hold[1]), 0.03, 1.0) * np.gradient(w)
        w = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
        w = w / w[-1]
    length = rng.uniform(*coverage)
    phase = rng.uniform(-phase_offset, phase_offset) + length * w
    postures = ideal_posture(phase, radius_cm)
    drift = np.radians(drift_deg) * rng.normal(size=N_JOINTS)
    postures = postures + t[:, None] * drift[None, :]
    postures = postures + np.radians(noise_deg) * rng.normal(size=postures.shape)
    seconds = duration_s * rng.uniform(0.85, 1.15)
    # The cap turns while the fingers squeeze and twist (about 20-60 % of the cycle).
    twist = np.radians(30.0) * (2.5 / radius_cm) ** 0.5
    ramp = np.clip((phase - 0.2) / 0.4, 0.0, 1.0)
    cap = twist * ramp * ramp * (3 - 2 * ramp)
    seq = Demonstration(
        sequence_id=sequence_id,
        radius_cm=float(radius_cm),
        postures=postures,
        time_s=t * seconds,
        cap_angle=cap - cap[0],
        seed=int(rng.integers(0, 2**31 - 1)),
        source="synthetic",
    )
    return seq, phase


def make_dataset(
    radii: SequenceABC[float] = DEFAULT_RADII,
    sequences_per_radius: int = 5,
    seed: int = 0,
    *,
    n_range: tuple[int, int] = (30, 45),
    return_phases: bool = False,
    **kwargs: float | tuple[float, float],
) -> Dataset | tuple[Dataset, list[np.ndarray]]:
    """A cap-turning-like dataset: ``sequences_per_radius`` sequences for each radius.

    Args:
        radii: cap radii [cm], in the order the sequences are written.
        sequences_per_radius: demonstrations per radius.
        seed: all randomness (warps, offsets, lengths, noise) derives from it.
        n_range: inclusive range of postures per sequence.
        return_phases: also return the true phase of every posture (per sequence).
        **kwargs: passed to :func:`make_sequence` (noise_deg, coverage, ...).
    """
    rng = np.random.default_rng(seed)
    sequences, phases = [], []
    for radius in radii:
        for _ in range(sequences_per_radius):
            n = int(rng.integers(n_range[0], n_range[1] + 1))
            seq, phase = make_sequence(len(sequences), float(radius), rng, n=n, **kwargs)
            sequences.append(seq)
            phases.append(phase)
    ds = Dataset(sequences, seed=seed, demonstrator_version="synthetic-1")
    return (ds, phases) if return_phases else ds


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m shared.synthetic", description=__doc__.split("\n")[0]
    )
    p.add_argument("path", help="output .npz dataset file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-radius", type=int, default=5, help="sequences per radius")
    p.add_argument(
        "--radii", type=float, nargs="+", default=list(DEFAULT_RADII), help="cap radii [cm]"
    )
    args = p.parse_args(argv)
    ds = make_dataset(args.radii, args.per_radius, args.seed)
    path = ds.save(args.path)
    n = sum(len(s) for s in ds.sequences)
    print(f"wrote {path}: {len(ds.sequences)} sequences, {n} postures, radii {ds.radii}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
