"""Controller settings (``MM_CONTROLLER_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.keys import DEFAULT_HAND, DEFAULT_TASK
from shared.settings import MMSettings
from shared.tasks.cap_turning import CYCLE_S


class ControllerSettings(MMSettings):
    model_config = SettingsConfigDict(env_prefix="MM_CONTROLLER_")

    hand: str = Field(default=DEFAULT_HAND, pattern=keys.CHUNK_PATTERN)
    manifold: str = Field(default=DEFAULT_TASK, description="default manifold name in the store")
    rate_hz: float = Field(
        default=250.0, gt=0, le=2000, description="command rate [Hz of sim time]"
    )
    cycle_s: float = Field(
        default=CYCLE_S, gt=0.2, le=60, description="sim seconds per manifold cycle at speed 1"
    )
    approach_s: float = Field(default=0.6, gt=0, le=10, description="move to the pre-grasp [s]")
    close_s: float = Field(default=1.8, gt=0, le=10, description="longest closing sweep [s]")
    open_beyond_cm: float = Field(
        default=0.5, ge=0, le=2, description="start closing this far beyond the largest radius [cm]"
    )
    close_beyond_cm: float = Field(
        default=2.0, ge=0, le=3, description="close at most this far below the smallest radius [cm]"
    )
    squeeze_cm: float = Field(
        default=0.2, ge=0, le=1, description="after contact, close this much further [cm]"
    )
    settle_s: float = Field(default=0.4, ge=0, le=5, description="hold after first contact [s]")
    lease_ttl_s: float = Field(
        default=5.0,
        gt=0.0,
        le=600.0,
        description="the physics lease of a turn lapses this long after its last target",
    )
    physics_timeout_s: float = Field(
        default=1.0, gt=0, le=30, description="stop streaming when physics is gone this long"
    )
    state_timeout_s: float = Field(
        default=5.0, gt=0, le=120, description="no state for this long (wall clock) is an error"
    )
    track_gain: float = Field(
        default=12.0, ge=0, le=100, description="integral gain of the posture tracking [1/s]"
    )
    track_limit: float = Field(
        default=0.1, ge=0, le=1.0, description="bound of the tracking offset per joint [rad]"
    )
    telemetry_dir: Path = Field(default=Path("data/telemetry"))
