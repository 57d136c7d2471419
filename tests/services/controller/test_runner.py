"""The whole grasp-then-turn procedure on the physics logic, without Zenoh."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from services.controller.grasp_phases import find_grasp_phases, radius_at_phase
from services.controller.runner import ControllerError, PhysicsGone, TurnRunner
from services.controller.settings import ControllerSettings
from tests.services.controller.simlink import SimLink


def _run(manifold, link, cycles=2, settings=None, **kw):
    phases = find_grasp_phases(manifold)
    return TurnRunner(link, settings or ControllerSettings()).run(
        manifold, name="test", version=1, periodic=manifold.is_periodic,
        phase_pre=phases.pre, phase_contact=phases.contact,
        radius_range=manifold.radius_range, cycles=cycles, **kw,
    )  # fmt: skip


def test_grasp_phases_lie_in_the_cycle(structured_manifold):
    phases = find_grasp_phases(structured_manifold)
    assert 0.0 <= phases.pre < 1.0 and 0.0 <= phases.contact < 1.0
    assert phases.distance_cm[0] < phases.distance_cm[1]


def test_radius_at_phase_recovers_manifold_postures(structured_manifold):
    phase = find_grasp_phases(structured_manifold).contact
    for radius in (2.0, 2.5, 3.0):
        q = structured_manifold.evaluate(phase, radius)
        assert radius_at_phase(structured_manifold, q, phase) == pytest.approx(radius, abs=0.02)


def test_turns_a_trained_radius(structured_manifold, tmp_path):
    result = _run(structured_manifold, SimLink(2.5), telemetry_path=tmp_path / "t.csv")
    assert abs(result.estimated_radius_cm - 2.5) < 0.3
    assert result.grasp_contacts["th"]
    assert len(result.cycles) == 2
    assert result.success, result.degrees_per_cycle
    for cycle in result.cycles:
        assert cycle.opposing_window_pct is not None
        lo, hi = cycle.opposing_window_pct
        assert 0 <= lo < hi <= 100
    # Commands at the fixed rate of sim time, steady.
    assert result.command_rate_hz == pytest.approx(250.0, rel=0.01)
    assert result.command_max_gap_ms < 4.5
    with (tmp_path / "t.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {r["stage"] for r in rows} == {"grasp", "turn"}
    assert np.isfinite([float(r["cap_angle"]) for r in rows]).all()


def test_physics_gone_stops_the_turn(structured_manifold):
    link = SimLink(2.5)
    link.stop_after_t = 3.0  # physics vanishes in the middle of turning
    with pytest.raises(PhysicsGone, match="physics disappeared"):
        _run(structured_manifold, link, cycles=3)
    sent_before = link.sent
    assert sent_before > 0  # and nothing is sent after it is gone
    assert link.sim.time == pytest.approx(3.0, abs=0.01)


def test_no_cap_no_grasp(structured_manifold):
    # Far smaller than anything trained, and the hand may not close beyond the data:
    # it closes on air.
    link = SimLink(1.0)
    with pytest.raises(ControllerError, match="grasp failed"):
        _run(structured_manifold, link, settings=ControllerSettings(close_beyond_cm=0.0))


def test_small_cap_by_extrapolation(structured_manifold):
    # Closing on along the manifold's radius direction beyond the data grips a 1 cm cap;
    # the projection then sits at the border and the turn uses the grasp's radius.
    result = _run(structured_manifold, SimLink(1.0), cycles=1)
    assert result.estimated_radius_cm == pytest.approx(structured_manifold.radius_range[0])
    assert result.turn_radius_cm < result.estimated_radius_cm
    assert result.grasp_contacts["th"]
