"""Store settings (``MM_STORE_*``)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import MMSettings, load, read_secret

MiB = 1024 * 1024


class StoreSettings(MMSettings):
    """Every field is overridable by ``MM_STORE_<FIELD>``; the defaults serve one machine."""

    model_config = SettingsConfigDict(env_prefix="MM_STORE_")

    host: str = Field(default="127.0.0.1", description="interface to listen on")
    port: int = Field(default=8070, ge=1, le=65535)
    data_dir: Path = Field(default=Path("data/store"), description="where the SQLite file lives")
    database_url: str | None = Field(
        default=None,
        description="SQLAlchemy URL; default sqlite:///<data_dir>/store.sqlite3",
    )
    token: SecretStr | None = Field(
        default=None, description="when set, POST and DELETE need 'Authorization: Bearer <token>'"
    )
    token_file: Path | None = Field(
        default=None,
        description="a file holding the token (a compose secret); used when MM_STORE_TOKEN is unset",
    )
    max_body_bytes: int = Field(default=64 * MiB, ge=1024, le=4096 * MiB)
    max_samples: int = Field(default=100_000, ge=1, description="samples per uploaded model")
    max_points: int = Field(default=10_000, ge=1, description="points per evaluate/project call")
    max_steps: int = Field(default=10_000, ge=2, description="trajectory steps per call")
    cache_size: int = Field(default=32, ge=1, description="fitted models kept in memory")
    bus: bool = Field(default=True, description="publish announcements on Zenoh")
    migrate: bool = Field(default=True, description="run Alembic migrations at start-up")
    live_hand: str = Field(
        default="rh", pattern=r"^[A-Za-z0-9_.\-]+$", description="the hand the /live page shows"
    )
    log_level: str = Field(default="info", pattern=r"^(critical|error|warning|info|debug)$")
    # Test-only: hold every upload transaction open this long before committing,
    # so a test can kill the process inside it. Never set it in production.
    test_commit_delay_s: float = Field(default=0.0, ge=0.0, le=600.0)

    @model_validator(mode="after")
    def _default_database(self) -> StoreSettings:
        if self.token is None and self.token_file is not None:
            self.token = SecretStr(read_secret(self.token_file, "MM_STORE_TOKEN_FILE"))
        if self.token is not None and not self.token.get_secret_value().strip():
            self.token = None
        if not self.database_url:
            self.database_url = f"sqlite:///{self.data_dir / 'store.sqlite3'}"
        elif self.database_url.startswith("postgresql://"):
            # The installed driver is psycopg 3; plain postgresql:// would ask for psycopg2.
            self.database_url = "postgresql+psycopg://" + self.database_url.removeprefix(
                "postgresql://"
            )
        return self

    @property
    def token_value(self) -> str | None:
        return self.token.get_secret_value() if self.token is not None else None


@lru_cache
def get_settings() -> StoreSettings:
    """Settings from the environment (cached); ``load`` turns errors into one line."""
    return load(StoreSettings)
