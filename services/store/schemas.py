"""API shapes (pydantic 2), apart from the tables in ``models.py``.

Every float in a request is strict and finite (``FiniteFloat``: no NaN, no
infinity, no ``true`` or ``"1.5"``) and bounded; every list has a maximum
length, so the OpenAPI schema states the limits that the server enforces.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, Strict

from shared import keys
from shared.keys import DEFAULT_TASK
from shared.messages import FiniteFloat
from shared.messages.trainer import METHODS

# Names become Zenoh key chunks (``mm/store/manifolds/<name>``) and URL path
# segments: a letter or digit first, then letters, digits, ``_ . -``.
Name = Annotated[str, Field(pattern=keys.MANIFOLD_NAME_PATTERN, min_length=1, max_length=64)]

MAX_SAMPLES = 100_000
MAX_LATENT_DIM = 8
MAX_POSTURE_DIM = 256
MAX_POINTS = 10_000
MAX_STEPS = 10_000
MAX_ABS = 1e6
MAX_METRICS = 64
MAX_SEQUENCE_ID = 2**31 - 1

Value = Annotated[FiniteFloat, Field(ge=-MAX_ABS, le=MAX_ABS)]
LatentPoint = Annotated[list[Value], Field(min_length=1, max_length=MAX_LATENT_DIM)]
Posture = Annotated[list[Value], Field(min_length=1, max_length=MAX_POSTURE_DIM)]
StrictInt = Annotated[int, Strict()]
SequenceId = Annotated[StrictInt, Field(ge=0, le=MAX_SEQUENCE_ID)]
MetricName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}$")]
Scalar = (
    Annotated[FiniteFloat, Field(ge=-1e12, le=1e12)]
    | StrictInt
    | bool
    | Annotated[str, Field(max_length=1000)]
    | None
)
DimKey = Annotated[str, Field(pattern=r"^[0-9]{1,2}$")]
Positive = Annotated[FiniteFloat, Field(gt=0, le=1e12)]
ParamValue = (
    Scalar
    | Annotated[list[Scalar], Field(max_length=256)]
    | Annotated[dict[DimKey, Positive], Field(max_length=MAX_LATENT_DIM)]
)


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


# --- the model document (shared.ukr.UKR.to_dict()) -----------------------------------
LatentDim = Annotated[StrictInt, Field(ge=0, lt=MAX_LATENT_DIM)]


class TimeAxis(StrictModel):
    """Latent time: ``latent = origin + span * phase``; periodic with period ``span``."""

    dim: LatentDim
    periodic: bool = False
    origin: Value
    span: Positive


class ParameterAxis(StrictModel):
    """A task parameter on a latent dim: piecewise-linear ``knots`` -> ``latent_knots``."""

    name: MetricName = Field(examples=["radius_cm"])
    dim: LatentDim
    knots: Annotated[list[Value], Field(min_length=2, max_length=256)]
    latent_knots: Annotated[list[Value], Field(min_length=2, max_length=256)]


class ManifoldConventions(StrictModel):
    """What the latent dims of a Manipulation Manifold mean (``Manifold.conventions()``)."""

    version: Annotated[StrictInt, Field(ge=1, le=2)]
    method: Name
    task: Name
    time: TimeAxis
    parameters: Annotated[list[ParameterAxis], Field(min_length=1, max_length=MAX_LATENT_DIM)]
    extra: Annotated[dict[MetricName, Scalar], Field(max_length=64)] = Field(default_factory=dict)


class ModelDocument(StrictModel):
    """A fitted UKR as ``UKR.to_dict()`` / ``Manifold.to_dict()`` write it (docs/ukr.md).

    A Manifold's document adds ``manifold``: its conventions (time and parameter maps),
    kept as uploaded and returned unchanged by ``GET /manifolds/{name}/document``.
    """

    format: Literal["mm-ukr"]
    format_version: Literal[1]
    params: Annotated[dict[MetricName, ParamValue], Field(max_length=128)] = Field(
        description="hyper-parameters (the UKR constructor arguments)"
    )
    n_features_in: Annotated[StrictInt, Field(ge=1, le=MAX_POSTURE_DIM)]
    n_components: Annotated[StrictInt, Field(ge=1, le=MAX_LATENT_DIM)]
    latent_min: Annotated[list[Value], Field(min_length=1, max_length=MAX_LATENT_DIM)]
    latent_max: Annotated[list[Value], Field(min_length=1, max_length=MAX_LATENT_DIM)]
    periodic_width: Annotated[dict[DimKey, Positive], Field(max_length=MAX_LATENT_DIM)]
    n_iter: Annotated[StrictInt, Field(ge=0, le=2**31 - 1)]
    objective: Annotated[FiniteFloat, Field(ge=0)]
    cv_error: Annotated[FiniteFloat, Field(ge=0)]
    X: Annotated[list[LatentPoint], Field(min_length=2, max_length=MAX_SAMPLES)] = Field(
        description="latent points (n, q); dim 0 = time, dim 1 = radius"
    )
    Y: Annotated[list[Posture], Field(min_length=2, max_length=MAX_SAMPLES)] = Field(
        description="postures (n, D) [rad], JOINT_NAMES order for the hand"
    )
    sequence_ids: Annotated[list[SequenceId], Field(max_length=MAX_SAMPLES)] | None = Field(
        description="demonstration sequence of each sample (n,); null or [] for none"
    )
    objective_history: Annotated[list[FiniteFloat], Field(max_length=MAX_SAMPLES)]
    manifold: ManifoldConventions | None = Field(
        default=None, description="a Manipulation Manifold's conventions (absent for a plain UKR)"
    )


# --- manifolds -------------------------------------------------------------------
class ManifoldCreate(StrictModel):
    """An upload. Beyond this schema (JSON Schema cannot relate two lists' lengths), the
    store answers 422 naming the field unless: ``model.X`` and ``model.Y`` have the same
    number of rows n, each of one length (q = ``n_components``, D = ``n_features_in``);
    ``model.sequence_ids`` is null, empty or n long; the model loads (``UKR.from_dict``,
    and ``Manifold.from_dict`` for a 2-D latent space or with ``manifold``)."""

    name: Name
    task: Name = DEFAULT_TASK
    method: Name = Field(default=METHODS[0], examples=list(METHODS))
    model: ModelDocument
    metrics: Annotated[dict[MetricName, Value], Field(max_length=MAX_METRICS)] = Field(
        default_factory=dict,
        description="evaluation metrics of this fit, e.g. reconstruction error",
    )


def _utc(value: datetime) -> datetime:
    """SQLite hands back naive datetimes; every stored time is UTC."""
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value


UtcDatetime = Annotated[datetime, AfterValidator(_utc)]


class ManifoldCreated(BaseModel):
    name: str
    version: int
    task: str
    method: str
    created_at: UtcDatetime


class ManifoldSummary(BaseModel):
    name: str
    version: int = Field(description="the latest version")
    versions: list[int] = Field(description="every version that exists, ascending")
    task: str
    method: str
    n_samples: int
    latent_dim: int
    posture_dim: int
    metrics: dict[str, float]
    created_at: UtcDatetime


class ManifoldPage(BaseModel):
    items: list[ManifoldSummary]
    total: int
    offset: int
    limit: int


class ManifoldDetail(ManifoldSummary):
    hyperparams: dict[str, Any]
    sequence_ids: list[int] | None
    latent_min: list[float]
    latent_max: list[float]
    periodic: bool = Field(description="whether latent dim 0 (time) is periodic")
    radius_range_cm: Annotated[list[float], Field(min_length=2, max_length=2)] | None = Field(
        description="radii [cm] covered by the training data (None unless 2-D)"
    )
    checksums: dict[str, str] = Field(description="SHA-256 of each stored array")
    latent: list[list[float]] | None = Field(description="(n, q); omitted with ?arrays=false")
    postures: list[list[float]] | None = Field(description="(n, D); omitted with ?arrays=false")


class VersionDeleted(BaseModel):
    name: str
    version: int
    deleted: Literal[True] = True


# --- computing on a manifold ----------------------------------------------------------
class EvaluateRequest(StrictModel):
    latent: Annotated[list[LatentPoint], Field(min_length=1, max_length=MAX_POINTS)] = Field(
        description="latent points (m, q), q = the manifold's latent dimension"
    )


class EvaluateResponse(BaseModel):
    name: str
    version: int
    postures: list[list[float]] = Field(description="(m, D) postures [rad]")


class ProjectRequest(StrictModel):
    postures: Annotated[list[Posture], Field(min_length=1, max_length=MAX_POINTS)] = Field(
        description="postures (m, D), D = the manifold's posture dimension"
    )


class ProjectResponse(BaseModel):
    name: str
    version: int
    latent: list[list[float]] = Field(description="(m, q) latent points")
    residuals: list[float] = Field(description="(m,) reconstruction error of each posture")


class Trajectory(BaseModel):
    name: str
    version: int
    radius: float | None = Field(description="latent dim 1 [cm] (None for a 1-D manifold)")
    periodic: bool
    phase: list[float] = Field(description="phase of each step, 0 = 0 % .. 1 = 100 %")
    time: list[float] = Field(description="latent dim 0 at each step")
    latent: list[list[float]]
    postures: list[list[float]]


class Health(BaseModel):
    status: Literal["ok"]
    database: str
    bus: Literal["connected", "disabled"]
    manifolds: int


class ErrorDetail(BaseModel):
    """Body of every error answer (404, 401, 409, 413, 503, ...)."""

    detail: str


class CorruptData(BaseModel):
    """Body of a 500 for stored data that fails its check (never served)."""

    detail: str = Field(description="what failed: which array of which version, and how")
    error: Literal["corrupted_data", "database_error"]
    name: str | None = Field(default=None, description="the manifold")
    version: int | None = Field(default=None, description="the version")
    array: str | None = Field(default=None, description="'latent' or 'postures'")


class FieldError(BaseModel):
    type: str
    loc: list[str | int]
    msg: str


class ValidationErrorBody(BaseModel):
    """Body of a 422: what was wrong and where (the input is never echoed)."""

    detail: list[FieldError] | str
