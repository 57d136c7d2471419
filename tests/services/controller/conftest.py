"""Fixtures of the controller tests."""

from __future__ import annotations

import numpy as np
import pytest

from services.controller import cap
from services.controller.closed_loop import ClosedLoopConfig, ClosedLoopTurn
from services.controller.grasp_phases import find_grasp_phases
from services.controller.policy import GraspPlan


@pytest.fixture
def closed_loop_turn(structured_manifold):
    """A factory of the closed loop's turn on the suite's structured manifold, as the
    runner builds it after a grasp (at the contact phase unless ``phase0`` says)."""
    phases = find_grasp_phases(structured_manifold)
    lo, hi = structured_manifold.radius_range
    plan = GraspPlan(structured_manifold, q_start=np.zeros(24), phase_pre=phases.pre,
                     phase_contact=phases.contact, r_open=hi + 0.5, r_closed=lo - 2.0,
                     r_data_min=lo, r_data_max=hi)  # fmt: skip

    def make(
        config: ClosedLoopConfig,
        *,
        phase0: float | None = None,
        radius_cm: float = 2.5,
        cycle_s: float = 2.0,
    ) -> ClosedLoopTurn:
        return ClosedLoopTurn(
            plan, structured_manifold, phase0=phases.contact if phase0 is None else phase0,
            radius_cm=radius_cm, cycle_s=cycle_s, cycles=1, config=config,
        )  # fmt: skip

    return make


@pytest.fixture
def closed_trial(structured_manifold, default_dataset):
    """A factory of one seeded, perturbed (``default``) in-process trial of the closed loop
    on the suite's structured manifold and real physics, with ``config``'s knobs."""
    demonstrated = cap.demonstrated_degrees(default_dataset)

    def run(seed: int, config: ClosedLoopConfig, cycles: int = 1) -> cap.CapTrial:
        settings = cap.TrialSettings(perturb="default", cycles=cycles, demonstrated=demonstrated)
        backend = cap.InProcess({"structured": structured_manifold}, closed=config)
        return cap.run_trial(backend, seed, "structured-closed", settings)

    return run
