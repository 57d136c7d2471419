"""The scripted demonstrator: a human-like teleoperator for cap turning.

Built on :class:`shared.capturn.CapTurnCycle` (fingertip goals on the rim ->
IK). Each demonstration varies like a person's would, all seeded:

* grip geometry: twist amplitude (+-10 %), squeeze depth (+-0.7 mm), finger
  spread (+-10 %), thumb placement (+-4 deg), release offsets;
* timing: cycle duration (x0.9-1.15) and a smooth monotone time warp;
* a slightly different start phase (+-3 % of the cycle);
* tremor: band-limited noise (about 8-12 Hz, 0.003 rad rms) on every joint.

The output is glove-style joint targets at the control rate; the physics turns
them into the recorded (corrected) postures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared import hand_model as hm
from shared.capturn import CapTurnCycle
from shared.tasks.cap_turning import DEMONSTRATOR_VERSION

__all__ = ["CONTROL_RATE_HZ", "DEMONSTRATOR_VERSION", "LEAD_IN_S", "ScriptedDemo", "demonstration"]
CONTROL_RATE_HZ = 250.0
LEAD_IN_S = 0.6  # from the reset posture to the cycle start (not recorded)


@dataclass(frozen=True)
class ScriptedDemo:
    """Targets for one demonstration.

    Attributes:
        cycle: the (perturbed) cycle the targets follow.
        lead_in: (m, 24) targets from the reset posture to the cycle start.
        targets: (n, 24) targets of the recorded cycle at ``rate_hz``.
        rate_hz: control rate [1/s].
        seed: the seed that produced this demonstration.
    """

    cycle: CapTurnCycle
    lead_in: np.ndarray
    targets: np.ndarray
    rate_hz: float
    seed: int

    @property
    def duration_s(self) -> float:
        return len(self.targets) / self.rate_hz


def demonstration(
    radius_cm: float,
    seed: int,
    start_posture: np.ndarray,
    rate_hz: float = CONTROL_RATE_HZ,
    variation: float = 1.0,
) -> ScriptedDemo:
    """One seeded, human-like demonstration cycle for a cap radius.

    Args:
        radius_cm: cap radius [cm].
        seed: everything random derives from it.
        start_posture: (24,) posture the hand is in before the lead-in [rad].
        rate_hz: control rate of the targets.
        variation: scales every perturbation (0 = the ideal cycle).
    """
    rng = np.random.default_rng(seed)
    v = float(variation)

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi)) * v

    base = CapTurnCycle(cap_radius_cm=radius_cm)
    arc = min(2.1, 0.8 * radius_cm)
    cycle = CapTurnCycle(
        cap_radius_cm=radius_cm,
        twist_deg=round(base.twist_deg * (1 + u(-0.1, 0.1)), 2),
        squeeze_mm=round(base.squeeze_mm + u(-0.7, 0.7), 2),
        finger_arc_cm=round(arc * (1 + u(-0.1, 0.1)), 3),
        thumb_angle_deg=round(base.thumb_angle_deg + u(-4.0, 4.0), 2),
        release_out_mm=round(base.release_out_mm + u(-2.0, 2.0), 2),
        release_up_mm=round(base.release_up_mm + u(-3.0, 3.0), 2),
        duration_s=round(base.duration_s * (1 + u(-0.1, 0.15)), 3),
        start_angle_deg=round(base.start_angle_deg + u(-3.0, 3.0), 2),
    )
    n = max(2, round(cycle.duration_s * rate_hz))
    tau = np.arange(n) / n
    a, b = u(-0.05, 0.05), u(-0.025, 0.025)  # |2 pi a| + |4 pi b| < 1: monotone
    warp = tau + a * np.sin(2 * math.pi * tau) + b * np.sin(4 * math.pi * tau)
    start = u(-0.03, 0.03)
    targets = cycle.postures_at(start + warp)
    targets += _tremor(rng, n, rate_hz, rms=0.003 * v)
    targets = hm.clamp_to_ranges(targets)

    m = max(2, round(LEAD_IN_S * rate_hz))
    s = np.linspace(0.0, 1.0, m)[:, None]
    ease = s * s * (3 - 2 * s)
    lead_in = (1 - ease) * np.asarray(start_posture)[None, :] + ease * targets[0][None, :]
    return ScriptedDemo(cycle=cycle, lead_in=lead_in, targets=targets, rate_hz=rate_hz, seed=seed)


def _tremor(rng: np.random.Generator, n: int, rate_hz: float, rms: float) -> np.ndarray:
    """(n, 24) band-limited noise (about 8-12 Hz) with the given rms [rad]."""
    if rms <= 0:
        return np.zeros((n, hm.N_JOINTS))
    white = rng.normal(size=(n, hm.N_JOINTS))
    spec = np.fft.rfft(white, axis=0)
    freqs = np.fft.rfftfreq(n, d=1.0 / rate_hz)
    spec[(freqs < 8.0) | (freqs > 12.0)] = 0.0
    noise = np.fft.irfft(spec, n=n, axis=0)
    std = noise.std()
    return noise * (rms / std) if std > 0 else noise
