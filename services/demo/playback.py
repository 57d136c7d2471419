"""Open-loop playback of a posture cycle through the physics service: "turning success".

The demo report measures how well a movement turns the cap by playing it, without
any feedback, through the physics service's lockstep ``mm/physics/<hand>/step``
queryable (docs/physics.md): reset the scene to a cap radius, play ``cycles`` cycles
of a ``(steps, 24)`` posture trajectory at a given cycle duration, and read back
the cap angle and the fingertip contacts. The same function plays the contextual
ProMP's movement (``shared.promp``) and the manifold's trajectory at the true
radius, so the two are side by side.

How a cycle is played:

* the trajectory's postures sit at ``phases`` in [0, 1] (default: equidistant
  from 0 to 1 inclusive, like ``Manifold.trajectory`` of the paper manifold and
  ``ContextualProMP.trajectory``). If the last phase is below 1 the cycle is
  closed (the first posture is repeated at phase 1), as for a periodic manifold
  (``phase = k / steps``) or ``CapTurnCycle.postures()``;
* it is resampled linearly in phase to ``round(cycle_s * rate_hz)`` targets, each
  held for ``round(1 / (rate_hz * timestep))`` simulation steps;
* postures are clipped to the joint ranges first (``clamped_deg`` reports by how much;
  the service would refuse targets more than 0.5 rad out of range);
* the scene is reset with the hand at the first posture (``start_at_first=True``)
  and that posture is held for ``settle_s`` before the first cycle; turning is
  counted from the cap angle after the settling.

Example:
    >>> from shared import bus
    >>> with bus.open_session() as session:                     # doctest: +SKIP
    ...     phase, q = manifold.trajectory(2.5, steps=100)
    ...     result = play(session, q, cap_radius_cm=2.5, phases=phase, cycles=3)
    ...     result.turned_deg_per_cycle, result.contact_fraction["th"]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from shared import keys
from shared.errors import InputError
from shared.hand_model import FINGERTIPS, N_JOINTS, clamp_to_ranges
from shared.messages import HandState, ResetRequest
from shared.physics_client import PhysicsClient
from shared.tasks.cap_turning import CAP_RADIUS_CM_RANGE, CYCLE_S
from shared.util import positive_float

#: fingers that oppose the thumb in the cap-turning grasp
OPPOSING = ("ff", "mf", "rf")


class PlaybackError(InputError):
    """Bad playback input; the message names the parameter."""


class TrajectoryModel(Protocol):
    def trajectory(self, radius_cm: float, steps: int = 100) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class PlaybackResult:
    """What one playback achieved.

    Attributes:
        cap_radius_cm: the scene's cap radius.
        cycle_s: the cycle duration actually played (targets x hold x timestep) [s].
        turned_deg_per_cycle: cap angle gained in each cycle [deg] (positive = unscrewing).
        contact_fraction: per fingertip, the fraction of the played states (settling
            excluded) in which its distal capsule touches the cap.
        grasp_fraction: fraction of the states in which the thumb and at least one of
            FF/MF/RF touch the cap at the same time.
        contact_fraction_per_cycle: ``contact_fraction`` for each cycle.
        clamped_deg: the largest joint correction of clipping the trajectory to the
            joint ranges [deg] (0 = the trajectory was within range).
        n_states: played states (one per target).
        final_state: the last state.
    """

    cap_radius_cm: float
    cycle_s: float
    turned_deg_per_cycle: list[float]
    contact_fraction: dict[str, float]
    grasp_fraction: float
    contact_fraction_per_cycle: list[dict[str, float]] = field(default_factory=list)
    clamped_deg: float = 0.0
    n_states: int = 0
    final_state: HandState | None = None

    @property
    def total_turned_deg(self) -> float:
        return float(sum(self.turned_deg_per_cycle))

    @property
    def mean_turned_deg(self) -> float:
        return self.total_turned_deg / max(len(self.turned_deg_per_cycle), 1)

    def summary(self) -> dict[str, float]:
        """Flat floats (JSON-able, one row of a report table)."""
        out = {
            "cap_radius_cm": self.cap_radius_cm,
            "cycle_s": self.cycle_s,
            "cycles": float(len(self.turned_deg_per_cycle)),
            "turned_deg_total": self.total_turned_deg,
            "turned_deg_per_cycle_mean": self.mean_turned_deg,
            "turned_deg_per_cycle_min": float(min(self.turned_deg_per_cycle, default=0.0)),
            "grasp_fraction": self.grasp_fraction,
            "clamped_deg": self.clamped_deg,
        }
        out.update({f"contact_fraction_{t}": v for t, v in self.contact_fraction.items()})
        return out


def _positive(value: Any, name: str) -> float:
    return positive_float(value, name, PlaybackError)


def check_cycle(postures: Any, phases: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``(phases (m,), postures (m, 24))`` of one closed cycle (phase 1 = phase 0)."""
    q = np.asarray(postures, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != N_JOINTS or len(q) < 2:
        raise PlaybackError(f"postures must have shape (steps >= 2, {N_JOINTS}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PlaybackError("postures contain NaN or infinity")
    if phases is None:
        p = np.linspace(0.0, 1.0, len(q))
    else:
        p = np.asarray(phases, dtype=np.float64)
        if p.shape != (len(q),):
            raise PlaybackError(f"phases must have shape ({len(q)},), got {p.shape}")
        if not np.all(np.isfinite(p)) or p[0] < 0 or p[-1] > 1 or np.any(np.diff(p) <= 0):
            raise PlaybackError("phases must be finite, strictly increasing and within [0, 1]")
    if p[0] > 0:
        raise PlaybackError(f"phases must start at 0 (the cycle start), got {p[0]}")
    if p[-1] < 1:  # close the cycle: the next posture after the last one is the first
        p = np.append(p, 1.0)
        q = np.vstack([q, q[:1]])
    return p, q


def resample_cycle(postures: Any, n: int, phases: Any = None) -> np.ndarray:
    """``n`` targets (n, 24) at phases ``k / n``, linear in phase between the given postures."""
    p, q = check_cycle(postures, phases)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise PlaybackError(f"n must be an integer >= 2, got {n!r}")
    t = np.arange(int(n)) / int(n)
    return np.column_stack([np.interp(t, p, q[:, j]) for j in range(N_JOINTS)])


def _fractions(states: list[HandState]) -> tuple[dict[str, float], float]:
    if not states:
        return {t: 0.0 for t in FINGERTIPS}, 0.0
    touch = np.array(
        [[t in s.contacts and s.contacts[t].touching for t in FINGERTIPS] for s in states],
        dtype=bool,
    )
    frac = {t: float(v) for t, v in zip(FINGERTIPS, touch.mean(axis=0), strict=True)}
    th = touch[:, FINGERTIPS.index("th")]
    opp = touch[:, [FINGERTIPS.index(t) for t in OPPOSING]].any(axis=1)
    return frac, float(np.mean(th & opp))


def play(
    session: Any,
    postures: Any,
    cap_radius_cm: float,
    *,
    phases: Any = None,
    cycles: int = 3,
    cycle_s: float = CYCLE_S,
    rate_hz: float = 250.0,
    settle_s: float = 0.2,
    start_at_first: bool = True,
    seed: int | None = 0,
    hand: str = keys.DEFAULT_HAND,
    timeout_s: float = 60.0,
) -> PlaybackResult:
    """Reset the scene to ``cap_radius_cm`` and play ``cycles`` cycles of ``postures`` open loop.

    Args:
        session: a Zenoh session on the bus (``shared.bus.open_session()``).
        postures: (steps, 24) joint angles [rad] of one cycle.
        cap_radius_cm: the cap radius of the scene (1.0-4.0).
        phases: phase in [0, 1] of each posture (default equidistant 0..1 inclusive).
        cycles: cycles to play.
        cycle_s: duration of one cycle [s of simulation time].
        rate_hz: target rate [1/s of simulation time] (250 = the service's state rate).
        settle_s: hold the first posture this long before the first cycle [s]; 0 = no hold.
        start_at_first: reset with the hand at the first posture (else the open posture).
        seed: the reset's seed (jitter of the initial posture; ``None`` = none).
        hand: the physics service's hand id.
        timeout_s: per step request.

    The physics service should run the lockstep clock (``MM_PHYSICS_CLOCK=lockstep``);
    in real time a step request is still served but results depend on timing.
    Raises :class:`PlaybackError` on bad input, ``shared.bus.BusError`` if the service
    refuses, is silent, or blows up.
    """
    r = _positive(cap_radius_cm, "cap_radius_cm")
    lo, hi = CAP_RADIUS_CM_RANGE
    if not lo <= r <= hi:
        raise PlaybackError(f"cap_radius_cm must be within {lo}..{hi}, got {r}")
    if isinstance(cycles, bool) or not isinstance(cycles, int | np.integer) or cycles < 1:
        raise PlaybackError(f"cycles must be an integer >= 1, got {cycles!r}")
    cycle_s = _positive(cycle_s, "cycle_s")
    rate_hz = _positive(rate_hz, "rate_hz")
    try:
        settle_s = float(settle_s)
    except (TypeError, ValueError):
        raise PlaybackError(f"settle_s must be a number, got {settle_s!r}") from None
    if not (math.isfinite(settle_s) and settle_s >= 0):
        raise PlaybackError(f"settle_s must be >= 0, got {settle_s!r}")
    n = round(cycle_s * rate_hz)
    if n < 2:
        raise PlaybackError(f"cycle_s * rate_hz must give at least 2 targets, got {n}")
    raw = resample_cycle(postures, n, phases)
    targets = clamp_to_ranges(raw)
    clamped_deg = float(np.degrees(np.max(np.abs(targets - raw))))

    physics = PhysicsClient(session, hand, timeout_s)
    # the hand and its clock are ours for the playback (a real-time physics waits)
    with physics.lease("playback", lockstep=True):
        return _play(physics, targets, r, seed, start_at_first, rate_hz, settle_s, cycles,
                     clamped_deg)  # fmt: skip


def _play(
    physics: PhysicsClient,
    targets: np.ndarray,
    r: float,
    seed: int | None,
    start_at_first: bool,
    rate_hz: float,
    settle_s: float,
    cycles: int,
    clamped_deg: float,
) -> PlaybackResult:
    reset = ResetRequest(cap_radius_cm=r, seed=seed,
                         q=targets[0].tolist() if start_at_first else None)  # fmt: skip
    desc = physics.reset(reset)
    n_steps = max(1, round(1.0 / (rate_hz * desc.timestep)))

    start_angle = 0.0
    n_settle = round(settle_s * rate_hz)
    if n_settle > 0:
        held = physics.step(np.repeat(targets[:1], n_settle, axis=0), n_steps)
        start_angle = held[-1].cap_angle

    turned, per_cycle, played = [], [], []
    prev = start_angle
    for _ in range(int(cycles)):
        states = physics.step(targets, n_steps)
        turned.append(float(np.degrees(states[-1].cap_angle - prev)))
        prev = states[-1].cap_angle
        per_cycle.append(_fractions(states)[0])
        played.extend(states)
    frac, grasp = _fractions(played)
    return PlaybackResult(
        cap_radius_cm=float(desc.cap_radius_cm),
        cycle_s=len(targets) * n_steps * float(desc.timestep),
        turned_deg_per_cycle=turned,
        contact_fraction=frac,
        grasp_fraction=grasp,
        contact_fraction_per_cycle=per_cycle,
        clamped_deg=clamped_deg,
        n_states=len(played),
        final_state=played[-1],
    )


def play_model(
    session: Any,
    model: TrajectoryModel,
    cap_radius_cm: float,
    *,
    steps: int = 100,
    condition_radius_cm: float | None = None,
    **kwargs: Any,
) -> PlaybackResult:
    """Play ``model.trajectory(radius, steps)`` (a Manifold or a ContextualProMP).

    The model is asked for its movement at ``condition_radius_cm`` (default: the true
    ``cap_radius_cm`` of the scene); ``kwargs`` go to :func:`play`.
    """
    radius = cap_radius_cm if condition_radius_cm is None else condition_radius_cm
    phase, q = model.trajectory(radius, steps)
    return play(session, q, cap_radius_cm, phases=phase, **kwargs)


__all__ = [
    "PlaybackError",
    "PlaybackResult",
    "check_cycle",
    "play",
    "play_model",
    "resample_cycle",
]
