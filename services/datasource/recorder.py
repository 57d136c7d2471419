"""Recording demonstrations through the physics service (no transport here).

The recorder resets the physics to the demonstration's cap, sends the lead-in
and the cycle's targets as lockstep ``step`` requests (asking back only the states
it samples), and keeps what the simulation reports: the **physics-corrected** 24 joint angles and the cap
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
LEASE_HOLDER = "datasource"  # how the physics lease names the recorder to others


class RecordError(OperationError):
    """A recording that could not be completed (the message says why)."""


class Physics(Protocol):
    """What the recorder needs from the physics service."""

    def reset(self, request: ResetRequest) -> object: ...

    def step(
        self, targets: np.ndarray, n_steps: int, sample: np.ndarray | None = None
    ) -> list[HandState]: ...


def sample_index(n_states: int, n_samples: int) -> np.ndarray:
    """The evenly spaced states of a cycle that are kept (the first and the last among them)."""
    return np.unique(np.round(np.linspace(0, n_states - 1, n_samples)).astype(int))


def run_sampled(
    physics: Physics, targets: np.ndarray, n_samples: int, n_steps: int = N_STEPS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive the targets and keep only the sampled states (the physics builds and sends
    no other): (postures, time_s from 0, cap_angle from 0)."""
    states = physics.step(targets, n_steps, sample=sample_index(len(targets), n_samples))
    q = np.array([s.q for s in states])
    t = np.array([s.t - states[0].t for s in states])
    cap = np.array([s.cap_angle - states[0].cap_angle for s in states])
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
        physics.step(d.lead_in, N_STEPS, sample=np.zeros(0, dtype=int))
        q, t, cap = run_sampled(physics, d.targets, n_samples)
        turned = float(np.degrees(cap[-1]))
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
    physics.step((1 - s) * start[None, :] + s * targets[0][None, :], N_STEPS, sample=[])
    q, t, cap = run_sampled(physics, targets, n_samples or len(targets))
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
