"""Settings of the physics service (``MM_PHYSICS_*``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.settings import MMSettings


class PhysicsSettings(MMSettings):
    """Environment variables ``MM_PHYSICS_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_PHYSICS_")

    hand: str = Field(
        default=keys.DEFAULT_HAND, pattern=keys.CHUNK_PATTERN, description="hand id in keys"
    )
    clock: Literal["realtime", "lockstep"] = Field(
        default="realtime",
        description="realtime: paced to the wall clock times `speed`; "
        "lockstep: time advances only on `step` requests",
    )
    speed: float = Field(default=1.0, gt=0.0, le=200.0, description="sim seconds per wall second")
    state_rate_hz: float = Field(
        default=250.0, ge=1.0, le=500.0, description="state publish rate [1/s of sim time]"
    )
    watchdog_s: float = Field(
        default=0.5,
        ge=0.0,
        le=3600.0,
        description="hold the posture when no target arrived for this long [wall s]; 0 = off",
    )
    cap_radius_cm: float = Field(default=2.5, ge=1.0, le=4.0, description="initial cap radius")
    report_s: float = Field(default=10.0, gt=0.0, description="clock statistics log interval")
    max_lag_s: float = Field(
        default=0.1, gt=0.0, description="falling this far behind counts an overrun [wall s]"
    )
