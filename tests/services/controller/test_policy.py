"""The controller's pure logic: clocks, plans and the measurements it reports."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller.policy import (
    CommandClock,
    CycleTable,
    GraspPlan,
    Sample,
    TurnPlan,
    analyse_cycles,
    opposing,
    rate_stats,
)


def test_command_clock_fixed_rate_without_bursts():
    clock = CommandClock(250.0)
    # States every 2 ms of sim time: a command every other state.
    sent = [t for t in np.arange(0, 0.1, 0.002) if clock.due(t)]
    assert len(sent) == 25
    np.testing.assert_allclose(np.diff(sent), 0.004, atol=1e-9)
    # A gap in the states does not cause a burst afterwards.
    clock = CommandClock(250.0)
    times = [0.0, 0.004, 0.008, 0.1, 0.102, 0.104, 0.108]
    assert [t for t in times if clock.due(t)] == [0.0, 0.004, 0.008, 0.1, 0.104, 0.108]


def test_rate_stats():
    t = np.arange(251) * 0.004
    stats = rate_stats(list(t))
    assert stats.commands == 251
    assert stats.rate_hz == pytest.approx(250.0)
    assert stats.jitter_ms == pytest.approx(0.0, abs=1e-9)
    assert rate_stats([1.0]).rate_hz == 0.0


def test_opposing_needs_thumb_and_finger():
    assert opposing({"th": True, "mf": True})
    assert not opposing({"th": True})
    assert not opposing({"ff": True, "mf": True})


def test_turn_plan_phase_and_end():
    plan = TurnPlan(phase0=0.3, radius_cm=2.0, cycle_s=2.0)
    assert plan.phase_at(0.0) == 0.3
    assert plan.phase_at(1.0) == pytest.approx(0.8)
    # 0.3 -> 1.0 is the initial partial cycle, then two full cycles end at phase 3.0.
    assert plan.end_time(2) == pytest.approx((3.0 - 0.3) * 2.0)


def _samples(phase0=0.3, cycles=3, per_cycle=200, window=(0.2, 0.35)):
    phases = phase0 + np.arange(int((cycles + 1 - phase0) * per_cycle) + 1) / per_cycle
    samples, cap = [], 0.0
    for p in phases:
        local = p % 1.0
        grip = window[0] <= local <= window[1]
        any_c = window[0] - 0.05 <= local <= window[1] + 0.05
        if grip:
            cap += np.radians(15.0) / ((window[1] - window[0]) * per_cycle)
        samples.append(
            Sample(t=p, phase=float(p), cap_angle=cap,
                   touching={"th": grip, "mf": any_c, "ff": False, "rf": False, "lf": False})
        )  # fmt: skip
    return samples


def test_analyse_cycles_windows_and_degrees():
    results = analyse_cycles(_samples())
    assert [c.index for c in results] == [1, 2, 3]
    for c in results:
        assert c.degrees == pytest.approx(15.0, rel=0.05)
        assert c.opposing_window_pct == pytest.approx((20.0, 35.0), abs=0.6)
        assert c.contact_window_pct == pytest.approx((15.0, 40.0), abs=0.6)
        assert c.turned
    assert analyse_cycles([]) == []


def test_skipped_states_before_a_cycle_end_do_not_drop_the_cycle():
    # the Zenoh link skips a backlog of stale states when the controller lags
    gappy = [s for s in _samples() if not (1.9 < s.phase < 2.0 or 3.93 < s.phase < 4.0)]
    results = analyse_cycles(gappy)
    assert [c.index for c in results] == [1, 2, 3]
    assert all(c.degrees == pytest.approx(15.0, rel=0.05) for c in results)


def test_incomplete_last_cycle_is_not_reported():
    samples = _samples(cycles=2)
    cut = [s for s in samples if s.phase < 2.6]
    assert [c.index for c in analyse_cycles(cut)] == [1]


class _LineManifold:
    """f(phase, r) = phase * a + r * b: enough to check the grasp plan's path."""

    a = np.linspace(0, 1, 24)
    b = np.linspace(1, 0, 24)

    def evaluate(self, phase, radius):
        return np.outer(phase, self.a) + np.outer(radius, self.b)

    def project(self, posture):  # pragma: no cover - not used here
        raise AssertionError


def test_grasp_plan_approaches_follows_then_closes():
    m = _LineManifold()
    plan = GraspPlan(m, q_start=np.zeros(24), phase_pre=0.2, phase_contact=0.35,
                     r_open=3.5, r_closed=1.0, approach_s=0.5, follow_s=0.5, close_s=1.0)  # fmt: skip
    q0, _, _ = plan.target(0.0)
    np.testing.assert_allclose(q0, 0.0)
    q1, phase, r = plan.target(0.5)
    np.testing.assert_allclose(q1, m.evaluate([0.2], [3.5])[0])
    _, phase, r = plan.target(1.0)
    assert (phase, r) == (0.35, 3.5)
    _, phase, r = plan.target(1.5)
    assert phase == 0.35 and r == pytest.approx(2.25)
    _, _, r = plan.target(5.0)
    assert r == 1.0


def test_posture_extrapolates_linearly_beyond_the_trained_radii():
    class Saturating(_LineManifold):  # like kernel regression: flat outside [1.5, 3.5]
        def evaluate(self, phase, radius):
            return super().evaluate(phase, np.clip(radius, 1.5, 3.5))

    plan = GraspPlan(Saturating(), q_start=np.zeros(24), phase_pre=0.2, phase_contact=0.35,
                     r_open=4.0, r_closed=0.5, r_data_min=1.5, r_data_max=3.5)  # fmt: skip
    line = _LineManifold()
    for r in (0.5, 1.0, 2.5, 4.0):  # the line continued, not the saturated value
        np.testing.assert_allclose(plan.posture(0.3, r), line.evaluate([0.3], [r])[0])
    np.testing.assert_allclose(plan.postures(np.array([0.1, 1.3]), 4.0),
                               line.evaluate([0.1, 0.3], [4.0, 4.0]))  # fmt: skip


def test_cycle_table_matches_the_manifold():
    plan = GraspPlan(_LineManifold(), q_start=np.zeros(24), phase_pre=0.2, phase_contact=0.35,
                     r_open=3.5, r_closed=1.0)  # fmt: skip
    table = CycleTable(plan, 2.0, steps=64)
    for phase in (0.0, 0.123, 0.5, 0.999, 1.25, 3.7):
        np.testing.assert_allclose(table(phase), plan.posture(phase, 2.0), atol=1e-9)
    # the last row is f(100 %): approaching the border does not blend in f(0 %)
    np.testing.assert_allclose(table.table[-1], plan.posture(1.0 - 1e-12, 2.0), atol=1e-9)
