"""Settings of the physics service (``MM_PHYSICS_*``)."""

from __future__ import annotations

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from shared import keys, tasks
from shared.messages.physics import Clock
from shared.settings import MMSettings


class PhysicsSettings(MMSettings):
    """Environment variables ``MM_PHYSICS_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_PHYSICS_")

    hand: str = Field(
        default=keys.DEFAULT_HAND, pattern=keys.CHUNK_PATTERN, description="hand id in keys"
    )
    clock: Clock = Field(
        default="realtime",
        description="realtime: paced to the wall clock times `speed`; "
        "lockstep: time advances only on `step` requests",
    )
    speed: float = Field(default=1.0, gt=0.0, le=200.0, description="sim seconds per wall second")
    task: str = Field(
        default=keys.DEFAULT_TASK,
        description=f"the task simulated ({', '.join(tasks.names())}; shared.tasks)",
    )
    initial_reset: str = Field(
        default="{}",
        description="the scene at start-up: a JSON reset request of the task "
        '(e.g. {"cap_radius_cm": 2.0})',
    )
    state_rate_hz: float | None = Field(
        default=None,
        ge=1.0,
        le=500.0,
        description="state publish rate [1/s of sim time] (default: the task's)",
    )
    watchdog_s: float = Field(
        default=0.5,
        ge=0.0,
        le=3600.0,
        description="hold the posture when no target arrived for this long [wall s]; 0 = off",
    )
    render_queue: int = Field(
        default=4, ge=1, le=64, description="renders waiting at most; more are answered busy"
    )
    report_s: float = Field(default=10.0, gt=0.0, description="clock statistics log interval")
    max_lag_s: float = Field(
        default=0.1, gt=0.0, description="falling this far behind counts an overrun [wall s]"
    )

    @field_validator("task")
    @classmethod
    def _known_task(cls, value: str) -> str:
        tasks.get(value)  # UnknownTask names the tasks there are
        return value
