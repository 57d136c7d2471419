"""Controller messages: the turn request and its result."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from shared.keys import DEFAULT_TASK
from shared.messages.core import FiniteFloat, KeyChunk, Message, Request


class TurnRequest(Request):
    """``mm/controller/<hand>/turn``: grasp the cap in the scene, infer its radius, turn it.

    The manifold used is ``manifold`` or, when ``method`` is given,
    ``<manifold>-<method>`` (the names ``manifolds train`` and the demo use).
    """

    manifold: KeyChunk = DEFAULT_TASK
    method: KeyChunk | None = None
    cycles: Annotated[int, Field(ge=1, le=1000)] = 3
    speed: Annotated[FiniteFloat, Field(gt=0.05, le=20.0)] = Field(
        default=1.0, description="manifold cycles per nominal cycle time (1 = demonstrated speed)"
    )
    telemetry: bool = Field(default=False, description="write a per-sample CSV telemetry file")
    closed_loop: bool = Field(
        default=False,
        description="the closed-loop turn (contact-aware phase, re-estimation, slip, release; "
        "docs/controller.md) instead of the open-loop one",
    )
    timeout_s: Annotated[FiniteFloat, Field(gt=0.0)] | None = Field(
        default=None,
        description="how long the requester waits for the reply [s]: when it runs out the "
        "controller abandons the turn and releases the hand (None: the turn runs to its end)",
    )

    @property
    def manifold_name(self) -> str:
        return f"{self.manifold}-{self.method}" if self.method else self.manifold


class CycleReport(Message):
    index: int
    degrees: FiniteFloat = Field(description="cap angle gained in this cycle [deg]")
    opposing_window_pct: list[FiniteFloat] | None = Field(
        description="[start, end] % of the cycle with thumb + finger contact"
    )
    contact_window_pct: list[FiniteFloat] | None = Field(
        description="[start, end] % of the cycle with any fingertip contact"
    )
    opposing_fraction: FiniteFloat
    contact_fraction: FiniteFloat
    turned: bool


class TurnReply(Message):
    """Reply of ``mm/controller/<hand>/turn`` (and ``manifolds turn --json``)."""

    manifold: str
    version: int | None
    periodic: bool
    estimated_radius_cm: FiniteFloat
    turn_radius_cm: FiniteFloat = Field(
        description="radius the cap was turned at: the estimate, or, when the projection sits "
        "at the border of the trained radii, the (extrapolated) radius the grasp closed at"
    )
    grasp_phase_pct: FiniteFloat
    free_projection_radius_cm: FiniteFloat = Field(
        description="radius of the plain 2-D projection of the grasp posture (for comparison)"
    )
    free_projection_phase_pct: FiniteFloat
    projection_residual: FiniteFloat
    grasp_contacts: dict[str, bool]
    grasp_time_s: FiniteFloat
    initial_turn_deg: FiniteFloat
    cycles: list[CycleReport]
    degrees_per_cycle: list[FiniteFloat]
    command_rate_hz: FiniteFloat
    command_jitter_ms: FiniteFloat
    command_max_gap_ms: FiniteFloat
    commands: int
    sim_time_s: FiniteFloat
    wall_time_s: FiniteFloat
    telemetry: str | None
    states_skipped: int = Field(
        default=0, description="stale states skipped to act on the newest (the controller lagged)"
    )
    closed_loop: bool = False
    net_rotation_deg: FiniteFloat = Field(
        default=0.0,
        description="cap angle gained from the first fingertip contact to the end [deg]",
    )
    max_backward_deg: FiniteFloat = Field(
        default=0.0, description="largest drop of the cap angle below its running maximum [deg]"
    )
    regrasps: int = Field(default=0, description="slips the closed loop regrasped after")
    success: bool
