"""The controller's decisions, free of any transport: what to command when, and what it did.

Everything here is a pure function of the manifold, the settings and the
physics states it is fed, so it is tested without Zenoh.

Phases are manifold time in cycles: 0 = 0 %, 1 = 100 % of the movement. On a
non-periodic manifold the phase wraps from 100 % back to 0 % (the paper's
reset, a jump in posture); on a periodic one the wrap is seamless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from shared.hand_model import FINGERTIPS
from shared.tasks.cap_turning import TURNED_DEG

FINGERS = tuple(t for t in FINGERTIPS if t != "th")


class ManifoldView(Protocol):
    """What the controller needs from a manifold (see shared/manifold.py)."""

    def evaluate(self, phase: np.ndarray, radius_cm: np.ndarray) -> np.ndarray: ...

    def project(self, posture: np.ndarray) -> tuple[float, float, float]: ...


def smoothstep(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * (3.0 - 2.0 * s)


def finger_on(touching: dict[str, bool]) -> bool:
    """At least one finger (not the thumb) on the cap."""
    return any(touching.get(f) for f in FINGERS)


def opposing(touching: dict[str, bool]) -> bool:
    """Thumb and at least one finger on the cap (a grip that can transmit a twist)."""
    return bool(touching.get("th")) and finger_on(touching)


# --- grasp ---------------------------------------------------------------------------------
@dataclass
class GraspPlan:
    """Approach the manifold's pre-contact posture, then close along the manifold.

    The hand first moves (smoothly, ``approach_s``) from where it is to the
    pre-grasp posture f(phase_pre, r_open), then follows the demonstrated
    closing motion f(phase, r_open) from ``phase_pre`` to ``phase_contact``,
    and then tightens along the radius dimension from ``r_open`` to
    ``r_closed`` (smaller radius = more closed hand) until the physics reports
    an opposing contact; failing that, it follows the demonstrated squeeze a
    little further in time at ``r_closed``. ``r_open`` and ``r_closed`` may lie
    beyond the trained radii (``r_data_min`` / ``r_data_max``): there the posture
    is extrapolated linearly along the manifold's radius direction, so a cap the
    manifold's largest radius already touches is approached from further out and
    one smaller than the data is still closed on. Times are relative to the
    start of the grasp [s].
    """

    manifold: ManifoldView
    q_start: np.ndarray
    phase_pre: float
    phase_contact: float
    r_open: float
    r_closed: float
    approach_s: float = 0.6
    follow_s: float = 0.5
    close_s: float = 1.2
    deepen_s: float = 0.6
    deepen_phase: float = 0.12
    hold_s: float = 0.8  # the gentle servos lag the sweep: wait at the end before giving up
    r_data_min: float | None = None  # smallest trained radius [cm]
    r_data_max: float | None = None  # largest trained radius [cm]
    extrapolation_cm: float = 0.5  # radius step the linear extrapolation is taken over

    def __post_init__(self) -> None:
        self.q_pre = self.posture(self.phase_pre, self.r_open)

    def posture(self, phase: float, radius: float) -> np.ndarray:
        """f(phase, radius) (24,), extrapolated linearly beyond the trained radii."""
        return self.postures(np.array([phase]), radius)[0]

    def postures(self, phases: np.ndarray, radius: float) -> np.ndarray:
        """f(phases, radius) (n, 24), extrapolated linearly beyond the trained radii."""
        p = np.asarray(phases, dtype=np.float64) % 1.0
        # Beyond the data the manifold saturates; keep opening / closing along its radius
        # direction at the nearest trained radius (linear extrapolation).
        edge = None
        if self.r_data_min is not None and radius < self.r_data_min:
            edge, inner = self.r_data_min, self.r_data_min + self.extrapolation_cm
        elif self.r_data_max is not None and radius > self.r_data_max:
            edge, inner = self.r_data_max, self.r_data_max - self.extrapolation_cm
        if edge is None:
            return self.manifold.evaluate(p, np.full(len(p), radius))
        both = self.manifold.evaluate(np.concatenate([p, p]), np.repeat([edge, inner], len(p)))
        q0, q1 = both[: len(p)], both[len(p) :]
        return q0 + (radius - edge) / (edge - inner) * (q0 - q1)

    @property
    def duration_s(self) -> float:
        return self.approach_s + self.follow_s + self.close_s + self.deepen_s + self.hold_s

    def target(self, t: float) -> tuple[np.ndarray, float, float]:
        """(posture, phase, radius) commanded at grasp time ``t``."""
        if t < self.approach_s:
            s = smoothstep(t / self.approach_s)
            return (1 - s) * self.q_start + s * self.q_pre, self.phase_pre, self.r_open
        t -= self.approach_s
        if t < self.follow_s:
            phase = self.phase_pre + (self.phase_contact - self.phase_pre) * smoothstep(
                t / self.follow_s
            )
            return self.posture(phase, self.r_open), phase, self.r_open
        t -= self.follow_s
        if t < self.close_s:
            radius = self.r_open + (self.r_closed - self.r_open) * t / self.close_s
            return self.posture(self.phase_contact, radius), self.phase_contact, radius
        # Still no grip (a cap smaller than the data covers): go deeper into the
        # demonstrated squeeze at the most closed radius, then wait there.
        s = smoothstep((t - self.close_s) / self.deepen_s)
        phase = self.phase_contact + self.deepen_phase * s
        return self.posture(phase, self.r_closed), phase, self.r_closed


# --- turning -------------------------------------------------------------------------------
@dataclass(frozen=True)
class TurnPlan:
    """Advance the manifold time from the grasp phase at a fixed radius."""

    phase0: float
    radius_cm: float
    cycle_s: float  # sim seconds per manifold cycle

    def phase_at(self, t: float) -> float:
        """Unwrapped phase (cycles) at turn time ``t`` [s]; manifold time is ``phase % 1``."""
        return self.phase0 + t / self.cycle_s

    def time_of_phase(self, phase: float) -> float:
        return (phase - self.phase0) * self.cycle_s

    def end_time(self, cycles: int) -> float:
        """Turn time at which ``cycles`` full cycles (0 % to 100 %) after the grasp are done."""
        return self.time_of_phase(math.floor(self.phase0) + 1 + cycles)


class CycleTable:
    """One cycle of postures at the turn's fixed radius, sampled densely.

    The turn needs f(t, r) at one radius for every state (1000 per second of wall
    time when physics runs at 4x); a kernel sum over every training sample costs
    ~0.1 ms, a lookup with linear interpolation in 2048 steps per cycle a few
    microseconds, and the difference is below 0.01 deg (one command step is 1/550
    of a cycle). Row ``K`` is f(100 %): on a non-periodic manifold the wrap back to 0 %
    stays the paper's jump.
    """

    def __init__(self, plan: GraspPlan, radius: float, steps: int = 2048) -> None:
        self.steps = steps
        phases = np.arange(steps + 1) / steps
        phases[-1] = 1.0 - 1e-12  # f(100 %), not f(0 %) after the modulo
        self.table = plan.postures(phases, radius)

    def __call__(self, phase: float) -> np.ndarray:
        x = (phase % 1.0) * self.steps
        i = min(int(x), self.steps - 1)
        w = x - i
        return (1.0 - w) * self.table[i] + w * self.table[i + 1]


# --- measuring -------------------------------------------------------------------------------
@dataclass
class Sample:
    t: float  # sim time [s]
    phase: float  # unwrapped phase commanded at that time (cycles)
    cap_angle: float  # [rad]
    touching: dict[str, bool]
    forces: dict[str, float] = field(default_factory=dict)


def _longest_run(mask: np.ndarray) -> tuple[int, int] | None:
    """(first, last) index of the longest run of True, or None."""
    best, start, best_len = None, None, 0
    for i, v in enumerate(np.append(mask, False)):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best_len:
                best, best_len = (start, i - 1), i - start
            start = None
    return best


@dataclass
class CycleResult:
    index: int  # 1, 2, ... full cycles after the grasp
    degrees: float  # cap angle gained [deg]
    opposing_window_pct: tuple[float, float] | None  # thumb + finger contact, % of the cycle
    contact_window_pct: tuple[float, float] | None  # any fingertip contact
    opposing_fraction: float  # share of the cycle with opposing contact
    contact_fraction: float

    @property
    def turned(self) -> bool:
        return self.degrees > TURNED_DEG


def analyse_cycles(samples: list[Sample]) -> list[CycleResult]:
    """Split the turn into full manifold cycles (0 % .. 100 %) and measure each."""
    if not samples:
        return []
    phase = np.array([s.phase for s in samples])
    cap = np.array([s.cap_angle for s in samples])
    opp = np.array([opposing(s.touching) for s in samples])
    anyc = np.array([any(s.touching.values()) for s in samples])
    first_full = math.floor(phase[0]) + 1
    results = []
    k = first_full
    while True:
        rows = np.flatnonzero((phase >= k) & (phase < k + 1))
        if len(rows) < 2 or rows[-1] + 1 >= len(phase):
            break  # no sample at or past its end: an incomplete last cycle is not a cycle
        local = (phase[rows] - k) * 100.0
        windows = []
        for mask in (opp[rows], anyc[rows]):
            run = _longest_run(mask)
            windows.append(None if run is None else (float(local[run[0]]), float(local[run[1]])))
        end = rows[-1] + 1  # the first sample of the next cycle (or the one ending the turn)
        results.append(
            CycleResult(
                index=k - first_full + 1,
                degrees=float(np.degrees(cap[end] - cap[rows[0]])),
                opposing_window_pct=windows[0],
                contact_window_pct=windows[1],
                opposing_fraction=float(opp[rows].mean()),
                contact_fraction=float(anyc[rows].mean()),
            )
        )
        k += 1
    return results


@dataclass(frozen=True)
class RateStats:
    commands: int
    rate_hz: float  # achieved, per second of sim time
    jitter_ms: float  # std of the command intervals [ms of sim time]
    max_gap_ms: float


def rate_stats(command_times: list[float]) -> RateStats:
    t = np.asarray(command_times, dtype=float)
    if len(t) < 2:
        return RateStats(len(t), 0.0, 0.0, 0.0)
    dt = np.diff(t)
    return RateStats(
        commands=len(t),
        rate_hz=float((len(t) - 1) / (t[-1] - t[0])) if t[-1] > t[0] else 0.0,
        jitter_ms=float(dt.std() * 1e3),
        max_gap_ms=float(dt.max() * 1e3),
    )


class CommandClock:
    """Decides, from the simulation clock, when the next command is due (fixed rate)."""

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.next_t: float | None = None

    def due(self, sim_t: float) -> bool:
        if self.next_t is None:
            self.next_t = sim_t
        if sim_t + 1e-9 >= self.next_t:
            # Skip missed slots instead of bursting to catch up.
            missed = math.floor((sim_t - self.next_t) / self.period + 1e-9)
            self.next_t += (missed + 1) * self.period
            return True
        return False


class PostureTracker:
    """Integral correction of the joint targets, so the hand's posture follows the manifold.

    The manifold holds *physics-corrected* postures: where the joints ended up,
    gravity sag and contact included, not the targets that put them there. The
    hand's position servos are gentle, so commanding such a posture as a target
    lands short of it (the sag counted twice) and presses on nothing. The
    tracker integrates the joint error into a bounded target offset: in free
    motion the measured posture converges on the manifold's; where the cap
    blocks a finger, the offset grows to its bound and becomes the grip force
    the demonstration had. ``gain`` [1/s], ``limit`` [rad].
    """

    def __init__(self, n_joints: int, gain: float = 12.0, limit: float = 0.1) -> None:
        self.gain = gain
        self.limit = limit
        self.offset = np.zeros(n_joints)
        self._t: float | None = None

    def command(self, t: float, desired: np.ndarray, measured: np.ndarray) -> np.ndarray:
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        self.offset = np.clip(
            self.offset + self.gain * dt * (desired - measured), -self.limit, self.limit
        )
        return desired + self.offset
