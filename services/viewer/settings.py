"""Viewer settings (``MM_VIEWER_*``)."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.settings import MMSettings


class ViewerSettings(MMSettings):
    """Every field is overridable by ``MM_VIEWER_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_VIEWER_")

    host: str = Field(default="127.0.0.1", description="interface to listen on (no auth: loopback)")
    port: int = Field(default=8071, ge=0, le=65535, description="0 = any free port")
    hand: str = Field(default=keys.DEFAULT_HAND, pattern=keys.CHUNK_PATTERN)
    fps: float = Field(default=10.0, gt=0.0, le=60.0, description="frames drawn per second")
    width: int = Field(default=480, ge=16, le=1280)
    height: int = Field(default=360, ge=16, le=960)
    camera: str | None = Field(
        default=None, pattern=keys.CHUNK_PATTERN, description="default: the task's first camera"
    )
    log_level: str = Field(default="info", pattern=r"^(critical|error|warning|info|debug)$")
