"""Open-loop playback through the real physics service (lockstep), and its input checks."""

from __future__ import annotations

import os
from collections.abc import Iterator

import numpy as np
import pytest

from services.demo.baseline import turning_comparison
from services.demo.playback import PlaybackError, check_cycle, play, play_model, resample_cycle
from shared import bus
from shared.capturn import CapTurnCycle
from shared.dataset import Dataset, Demonstration
from shared.promp import ContextualProMP
from shared.settings import BusSettings
from tests.utils import Proc, python_module

HAND = "pb"


def test_resample_closes_an_open_cycle() -> None:
    q = np.zeros((4, 24))
    q[:, 3] = [0.0, 0.1, 0.2, 0.3]
    phases = np.arange(4) / 4  # periodic sampling: phase 1 is phase 0 again
    p, closed = check_cycle(q, phases)
    assert p[-1] == 1.0 and np.array_equal(closed[-1], q[0])
    out = resample_cycle(q, 8, phases)
    np.testing.assert_allclose(out[:, 3], [0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.15])
    # default phases: 0 .. 1 inclusive, no closure (the last posture is phase 1)
    np.testing.assert_allclose(resample_cycle(q, 3)[:, 3], [0.0, 0.1, 0.2])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"postures": np.zeros((1, 24))}, "postures"),
        ({"postures": np.zeros((5, 23))}, "postures"),
        ({"postures": np.full((5, 24), np.nan)}, "postures"),
        ({"phases": np.linspace(0, 1, 4)}, "phases"),
        ({"phases": np.array([0, 0.5, 0.4, 0.8, 0.9])}, "phases"),
        ({"phases": np.linspace(0.1, 1, 5)}, "phases"),
        ({"cap_radius_cm": 9.0}, "cap_radius_cm"),
        ({"cap_radius_cm": "big"}, "cap_radius_cm"),
        ({"cycles": 0}, "cycles"),
        ({"cycle_s": -1.0}, "cycle_s"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"settle_s": -0.1}, "settle_s"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, name) -> None:
    args = {"postures": np.zeros((5, 24)), "cap_radius_cm": 2.5, **kwargs}
    with pytest.raises(PlaybackError, match=name):
        play(None, **args)  # validated before the bus is touched


@pytest.fixture(scope="module")
def physics(router_endpoint: str) -> Iterator[Proc]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_BUS_CONNECT=router_endpoint,
        MM_BUS_INSTANCE="baseline-playback",
        MM_PHYSICS_HAND=HAND,
        MM_PHYSICS_CLOCK="lockstep",
    )
    with python_module("services.physics", env=env) as proc:
        proc.wait_for_line("physics ready", timeout=60)
        yield proc
        assert proc.alive(), f"physics died:\n{proc.output[-3000:]}"
        assert proc.stop() == 0, proc.output[-3000:]


@pytest.mark.slow
def test_the_scripted_cycle_turns_the_cap(router: str, physics: Proc) -> None:
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    _, q = cycle.postures(rate_hz=50)
    phases = np.arange(len(q)) / len(q)  # postures() samples the cycle periodically
    with bus.open_session(BusSettings(connect=[router])) as session:
        result = play(session, q, 2.5, phases=phases, cycles=2, cycle_s=cycle.duration_s, hand=HAND)
        again = play(session, q, 2.5, phases=phases, cycles=2, cycle_s=cycle.duration_s, hand=HAND)
    assert len(result.turned_deg_per_cycle) == 2
    assert result.turned_deg_per_cycle[0] > 2.0, result
    assert result.total_turned_deg > 4.0, result
    assert result.contact_fraction["th"] > 0.1 and result.grasp_fraction > 0.1, result
    assert result.cycle_s == pytest.approx(cycle.duration_s)
    assert result.n_states == 2 * round(cycle.duration_s * 250)
    assert result.clamped_deg < 1e-6  # the IK cycle is within the joint ranges
    assert result.summary()["turned_deg_total"] == result.total_turned_deg
    # lockstep + the same reset (seed) + the same requests: the same outcome
    assert again.turned_deg_per_cycle == result.turned_deg_per_cycle


def _scripted_dataset(radii=(2.0, 2.5, 3.0), per_radius: int = 2) -> Dataset:
    """Kinematic (not physics-corrected) scripted cycles: 30-40 postures, varied durations."""
    seqs = []
    for r in radii:
        for k in range(per_radius):
            cycle = CapTurnCycle(cap_radius_cm=r, duration_s=2.0 + 0.2 * k, twist_deg=28 + 4 * k)
            n = 30 + 10 * k
            phase = np.arange(n) / n
            seqs.append(
                Demonstration(
                    sequence_id=len(seqs),
                    radius_cm=r,
                    postures=cycle.postures_at(phase),
                    time_s=phase * cycle.duration_s,
                    cap_angle=np.zeros(n),
                )
            )
    return Dataset(seqs)


@pytest.mark.slow
def test_promp_and_manifold_side_by_side(router: str, physics: Proc) -> None:
    ds = _scripted_dataset()
    with bus.open_session(BusSettings(connect=[router])) as session:
        promp = ContextualProMP(10, 1).fit(ds)
        result = play_model(session, promp, 2.5, cycles=1, cycle_s=2.2, hand=HAND)
        assert result.total_turned_deg > 2.0, result.summary()
        rows = turning_comparison(
            session,
            ds,
            cycles=1,
            hand=HAND,
            demonstrator=False,
            manifold_methods=("structured",),
            max_iter=20,
        )
    assert [(r["radius_cm"], r["model"], r["fit"]) for r in rows] == [
        (2.0, "promp", "trained"),
        (2.0, "structured", "trained"),
        (2.5, "promp", "trained"),
        (2.5, "structured", "trained"),
        (3.0, "promp", "trained"),
        (3.0, "structured", "trained"),
        (2.5, "promp", "held out"),
        (2.5, "structured", "held out"),
    ]
    for row in rows:
        assert np.isfinite(row["turned_deg_per_cycle"]) and 0 <= row["grasp_fraction"] <= 1
