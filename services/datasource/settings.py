"""Settings of the datasource (``MM_DATASOURCE_*``)."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.settings import MMSettings


class DatasourceSettings(MMSettings):
    """Environment variables ``MM_DATASOURCE_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_DATASOURCE_")

    hand: str = Field(
        default="rh",
        pattern=keys.CHUNK_PATTERN,
        description="physics hand id to drive (a recording takes its lease and holds "
        "its clock in lockstep)",
    )
    lease_ttl_s: float = Field(
        default=30.0,
        gt=0.0,
        le=600.0,
        description="the physics lease lapses this long after the recording's last request",
    )
    min_turn_deg: float = Field(
        default=3.0, ge=0.0, description="a demonstration that turns the cap less is redone"
    )
    max_attempts: int = Field(default=6, ge=1, le=50, description="tries per sequence")
    step_timeout_s: float = Field(default=30.0, gt=0.0, description="physics request timeout")
