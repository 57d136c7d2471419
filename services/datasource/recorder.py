"""Recording demonstrations through the physics service (no transport here).

The recorder resets the physics to the demonstration's cap, sends the lead-in
and the cycle's targets as lockstep ``step`` requests, and keeps what the
simulation reports: the **physics-corrected** 24 joint angles and the cap
angle, sampled to 30-45 postures per sequence as in the paper. A scripted
demonstration that does not turn the cap by ``min_turn_deg`` is rejected and
redone with the next attempt's seed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from services.datasource import demonstrator as demo
from shared.dataset import Dataset, Demonstration
from shared.errors import OperationError
from shared.keys import DEFAULT_TASK
from shared.messages import HandState, ResetRequest

log = logging.getLogger("mm.datasource")

N_STEPS = 2  # physics steps per target (2 ms each: 250 Hz control)
SAMPLES_RANGE = (30, 45)  # postures per sequence, as in the paper
CHUNK = 500  # targets per step request


class RecordError(OperationError):
    """A recording that could not be completed (the message says why)."""


class Physics(Protocol):
    """What the recorder needs from the physics service."""

    def reset(self, request: ResetRequest) -> object: ...

    def step(self, targets: np.ndarray, n_steps: int) -> list[HandState]: ...


def run_targets(physics: Physics, targets: np.ndarray, n_steps: int = N_STEPS) -> list[HandState]:
    """Send targets in chunks; one state per target."""
    states: list[HandState] = []
    for i in range(0, len(targets), CHUNK):
        states += physics.step(targets[i : i + CHUNK], n_steps)
    return states


def sample_states(
    states: list[HandState], n_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Evenly spaced samples of a recorded cycle: (postures, time_s from 0, cap_angle from 0)."""
    idx = np.unique(np.round(np.linspace(0, len(states) - 1, n_samples)).astype(int))
    q = np.array([states[i].q for i in idx])
    t0 = states[0].t
    t = np.array([states[i].t - t0 for i in idx])
    cap0 = states[0].cap_angle
    cap = np.array([states[i].cap_angle - cap0 for i in idx])
    return q, t, cap


@dataclass
class Attempt:
    seed: int
    turned_deg: float
    accepted: bool


@dataclass
class Recorded:
    sequence: Demonstration
    attempts: list[Attempt] = field(default_factory=list)
    seconds: float = 0.0


def record_scripted(
    physics: Physics,
    radius_cm: float,
    sequence_id: int,
    seed: int,
    min_turn_deg: float = 3.0,
    max_attempts: int = 6,
) -> Recorded:
    """One scripted demonstration that turned the cap (redone until it does)."""
    t_start = time.perf_counter()
    attempts: list[Attempt] = []
    rng = np.random.default_rng([seed, sequence_id])
    n_samples = int(rng.integers(SAMPLES_RANGE[0], SAMPLES_RANGE[1] + 1))
    for attempt in range(max_attempts):
        sub_seed = int(np.random.default_rng([seed, sequence_id, attempt]).integers(2**31))
        physics.reset(ResetRequest(cap_radius_cm=radius_cm, seed=sub_seed))
        start = np.asarray(physics.step(np.empty((0, 24)), 1)[-1].q)
        d = demo.demonstration(radius_cm, sub_seed, start)
        run_targets(physics, d.lead_in)
        states = run_targets(physics, d.targets)
        q, t, cap = sample_states(states, n_samples)
        turned = float(np.degrees(states[-1].cap_angle - states[0].cap_angle))
        ok = turned >= min_turn_deg
        attempts.append(Attempt(sub_seed, turned, ok))
        if ok:
            seq = Demonstration(
                sequence_id=sequence_id,
                radius_cm=float(radius_cm),
                postures=q,
                time_s=t,
                cap_angle=cap,
                seed=sub_seed,
                source="scripted",
            )
            return Recorded(seq, attempts, time.perf_counter() - t_start)
        log.info(
            "r=%.2f cm sequence %d attempt %d turned only %.1f deg; redoing",
            radius_cm,
            sequence_id,
            attempt + 1,
            turned,
        )
    raise RecordError(
        f"r={radius_cm} cm sequence {sequence_id}: no demonstration turned the cap by "
        f"{min_turn_deg} deg in {max_attempts} attempts "
        f"(got {', '.join(f'{a.turned_deg:.1f}' for a in attempts)} deg)"
    )


def record_dataset(
    physics: Physics,
    radii_cm: Iterable[float],
    sequences: int,
    seed: int,
    min_turn_deg: float = 3.0,
    max_attempts: int = 6,
    on_sequence: Callable[[Recorded], None] | None = None,
    task: str = DEFAULT_TASK,
) -> tuple[Dataset, list[Recorded]]:
    """``sequences`` demonstrations per radius; ids run 0.. in radius order."""
    recorded: list[Recorded] = []
    sid = 0
    for radius in radii_cm:
        for _ in range(sequences):
            rec = record_scripted(physics, radius, sid, seed, min_turn_deg, max_attempts)
            recorded.append(rec)
            if on_sequence is not None:
                on_sequence(rec)
            sid += 1
    dataset = Dataset(
        [r.sequence for r in recorded],
        task=task,
        seed=seed,
        demonstrator_version=demo.DEMONSTRATOR_VERSION,
        created="",
    )
    return dataset, recorded


def replay_targets(
    physics: Physics,
    radius_cm: float,
    targets: np.ndarray,
    sequence_id: int = 0,
    n_samples: int | None = None,
    source: str = "glove",
    seed: int = 0,
) -> Demonstration:
    """Drive the physics with given (n, 24) targets at 250 Hz and record the corrected postures.

    Used by the glove-log replay; the cap angle gained is recorded, not checked.
    """
    physics.reset(ResetRequest(cap_radius_cm=radius_cm))
    start = np.asarray(physics.step(np.empty((0, 24)), 1)[-1].q)
    m = max(2, round(demo.LEAD_IN_S * demo.CONTROL_RATE_HZ))
    s = np.linspace(0.0, 1.0, m)[:, None]
    run_targets(physics, (1 - s) * start[None, :] + s * targets[0][None, :])
    states = run_targets(physics, targets)
    q, t, cap = sample_states(states, n_samples or len(states))
    return Demonstration(
        sequence_id=sequence_id,
        radius_cm=float(radius_cm),
        postures=q,
        time_s=t,
        cap_angle=cap,
        seed=seed,
        source=source,
    )


def summary_rows(dataset: Dataset, recorded: list[Recorded]) -> list[dict]:
    attempts: dict[float, int] = {}
    for r in recorded:
        attempts[r.sequence.radius_cm] = attempts.get(r.sequence.radius_cm, 0) + len(r.attempts)
    rows = dataset.summary()
    for row in rows:
        row["attempts"] = attempts.get(row["radius_cm"], row["sequences"])
    return rows


def format_table(rows: list[dict]) -> str:
    lines = [
        "| radius [cm] | sequences | postures | cap turned [deg] min / mean | attempts |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['radius_cm']:.2f} | {r['sequences']} | {r['postures']} | "
            f"{r['turned_deg_min']:.1f} / {r['turned_deg_mean']:.1f} | {r.get('attempts', '')} |"
        )
    return "\n".join(lines)
