"""Settings shared by every process: the bus wiring and the base class.

Each service has its own ``Settings`` class in ``services/<name>/settings.py``
built on :class:`MMSettings`; every field is overridable by an environment
variable ``MM_<GROUP>_<FIELD>``. The defaults serve a single machine.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn, TypeVar

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from shared import keys
from shared.errors import InputError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

EndpointList = Annotated[list[str], NoDecode]


def _split_endpoints(value: Any) -> Any:
    """Accept ``"tcp/a:1,tcp/b:2"`` (env form) as well as a list."""
    if isinstance(value, str):
        value = [part.strip() for part in value.split(",") if part.strip()]
    if isinstance(value, list):
        for endpoint in value:
            if not isinstance(endpoint, str) or "/" not in endpoint:
                raise ValueError(f"endpoint must look like tcp/127.0.0.1:7447, got {endpoint!r}")
        if not value:
            raise ValueError("at least one endpoint is required")
    return value


class MMSettings(BaseSettings):
    """Base of all settings classes: ``MM_``-prefixed env vars, unknown vars ignored."""

    model_config = SettingsConfigDict(env_prefix="MM_", extra="ignore", env_ignore_empty=True)


class BusSettings(MMSettings):
    """How a participant reaches the Zenoh router (``MM_BUS_*``)."""

    model_config = SettingsConfigDict(env_prefix="MM_BUS_")

    connect: EndpointList = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT],
        description="router endpoint(s), comma-separated",
    )
    connect_timeout_ms: int = Field(default=3000, ge=100, le=600_000)
    # A short link lease makes a frozen peer visible (liveliness) in about a second.
    lease_ms: int = Field(default=1000, ge=200, le=60_000)
    instance: str = Field(default="main", pattern=keys.CHUNK_PATTERN)
    # Credentials for a secured router (transport/auth/usrpwd; docs/operations.md).
    username: str | None = Field(default=None, pattern=r"^[A-Za-z0-9_.\-]+$")
    password: SecretStr | None = Field(default=None, description="or MM_BUS_PASSWORD_FILE")
    password_file: Path | None = Field(default=None, description="a file holding the password")
    tls_root_ca: Path | None = Field(
        default=None, description="CA certificate (PEM) that signed the router's tls/ certificate"
    )

    _split = field_validator("connect", mode="before")(_split_endpoints)

    @model_validator(mode="after")
    def _credentials(self) -> BusSettings:
        if self.password_file is not None:
            if self.password is not None:
                raise ValueError("set MM_BUS_PASSWORD or MM_BUS_PASSWORD_FILE, not both")
            try:
                self.password = SecretStr(self.password_file.read_text().strip())
            except OSError as exc:
                raise ValueError(f"MM_BUS_PASSWORD_FILE: cannot read it: {exc}") from None
        if (self.username is None) != (self.password is None):
            raise ValueError(
                "MM_BUS_USERNAME and MM_BUS_PASSWORD (or MM_BUS_PASSWORD_FILE) go together"
            )
        if self.tls_root_ca is not None and not self.tls_root_ca.is_file():
            raise ValueError(f"MM_BUS_TLS_ROOT_CA: no file {self.tls_root_ca}")
        return self


class RouterSettings(MMSettings):
    """The project's Zenoh router (``MM_ROUTER_*``)."""

    model_config = SettingsConfigDict(env_prefix="MM_ROUTER_")

    listen: EndpointList = Field(
        default_factory=lambda: [DEFAULT_ENDPOINT],
        description="listen endpoint(s), comma-separated",
    )
    lease_ms: int = Field(default=1000, ge=200, le=60_000)
    # Zenoh config file (json5) with the security sections: usrpwd, access_control, tls.
    config: Path | None = Field(default=None, description="router config file (json5)")

    _split = field_validator("listen", mode="before")(_split_endpoints)

    @field_validator("config")
    @classmethod
    def _config_exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"no file {v}")
        return v


class DataSettings(MMSettings):
    """Where files named on the bus live (``MM_DATA_DIR``): a request's ``out`` or
    ``dataset`` is a name inside this folder, never a path of its own."""

    data_dir: Path = Field(default=Path("data"), description="folder of bus-named files")

    def resolve(self, name: str, field: str) -> Path:
        """The file ``name`` inside ``data_dir``; InputError naming ``field`` for an
        absolute path, ``..``, or anything that would land outside it."""
        parts = Path(name).parts
        if not name or Path(name).is_absolute() or ".." in parts or "\\" in name:
            raise InputError(
                f"{field}: {name!r} is not a file name inside the data folder "
                f"(MM_DATA_DIR={self.data_dir}): no absolute paths, no '..'",
                field,
            )
        root = self.data_dir.resolve()
        path = (root / name).resolve()
        if root != path and root not in path.parents:  # e.g. through a symlink
            raise InputError(f"{field}: {name!r} leads outside the data folder", field)
        return path


class StoreClientSettings(MMSettings):
    """Where clients find the store's REST API (``MM_STORE_URL``)."""

    model_config = SettingsConfigDict(env_prefix="MM_STORE_")

    url: str = Field(default="http://127.0.0.1:8070", pattern=r"^https?://")
    token: str | None = Field(default=None, description="bearer token for writes")
    token_file: Path | None = Field(
        default=None, description="a file holding the token (used when MM_STORE_TOKEN is unset)"
    )
    timeout_s: float = Field(default=10.0, gt=0, le=600)
    upload_timeout_s: float = Field(
        default=60.0, gt=0, le=3600, description="per attempt of an upload (one large request)"
    )
    upload_attempts: int = Field(
        default=5, ge=1, le=20, description="attempts of an upload, all with one Idempotency-Key"
    )

    @model_validator(mode="after")
    def _token_from_file(self) -> StoreClientSettings:
        if self.token is None and self.token_file is not None:
            self.token = read_secret(self.token_file, "MM_STORE_TOKEN_FILE")
        return self


def read_secret(path: Path, variable: str) -> str:
    """The one-line secret in ``path`` (a compose secret file), stripped; never empty."""
    try:
        value = Path(path).read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise ValueError(f"{variable}: cannot read {path}: {exc.strerror}") from None
    if not value:
        raise ValueError(f"{variable}: {path} is empty")
    return value


class SettingsError(InputError):
    """An invalid setting; its message is one line naming the variable (the CLI exits 2)."""


S = TypeVar("S", bound=BaseSettings)


def load(cls: type[S], **overrides: Any) -> S:
    """Instantiate ``cls`` from the environment, failing with one clear line."""
    try:
        return cls(**overrides)
    except ValidationError as exc:
        prefix = cls.model_config.get("env_prefix", "")
        err = exc.errors(include_url=False)[0]
        if not err.get("loc"):  # a rule across fields: its message names the variables
            raise SettingsError(f"invalid settings {prefix}*: {err['msg']}") from None
        variable = f"{prefix}{err['loc'][0]}".upper()
        raise SettingsError(f"invalid setting {variable}: {err['msg']}") from None


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one line to stderr and exit (for CLI and service start-up errors)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def load_or_fail(cls: type[S], **overrides: Any) -> S:
    """:func:`load`, exiting with the one-line error (service and CLI start-up)."""
    try:
        return load(cls, **overrides)
    except SettingsError as exc:
        fail(str(exc))
