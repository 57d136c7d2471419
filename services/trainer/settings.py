"""Trainer settings (``MM_TRAINER_*``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import SettingsConfigDict

from shared import keys
from shared.keys import DEFAULT_TASK
from shared.settings import MMSettings


class TrainerSettings(MMSettings):
    """How the trainer service behaves; every field is ``MM_TRAINER_<FIELD>``."""

    model_config = SettingsConfigDict(env_prefix="MM_TRAINER_")

    task: str = Field(default=DEFAULT_TASK, pattern=keys.CHUNK_PATTERN)
    upload: bool = Field(default=True, description="upload results to the store over REST")
    figures_dir: Path | None = Field(
        default=None, description="write the latent-distribution and evaluation PNGs here"
    )
    progress_hz: float = Field(default=4.0, gt=0.0, le=50.0, description="max progress rate")
    max_demos: int = Field(default=1000, ge=1, le=100_000, description="demos kept in memory")
    max_iter: int | None = Field(
        default=None, ge=1, le=100_000, description="override the per-method iteration limit"
    )
    blas_threads: int = Field(
        default=1, ge=0, le=256, description="BLAS threads while training (0 = library default)"
    )
    min_sequences_per_radius: int = Field(
        default=2, ge=1, le=1000, description="refuse radii with fewer sequences"
    )
    evaluate: bool = Field(default=True, description="false: skip the evaluation of every job")
