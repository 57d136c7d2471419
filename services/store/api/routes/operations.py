"""Computing on a manifold: evaluate (latent -> postures), project, trajectory."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from services.store import compute
from services.store.api.common import (
    BODY,
    CORRUPT,
    INVALID,
    NOT_FOUND,
    NamePath,
    VersionQuery,
    error,
)
from services.store.api.common import version_or_404 as _row
from services.store.api.deps import SessionDep, SettingsDep, StateDep
from services.store.schemas import (
    MAX_STEPS,
    EvaluateRequest,
    EvaluateResponse,
    ProjectRequest,
    ProjectResponse,
    Trajectory,
)

router = APIRouter(prefix="/manifolds", tags=["operations"])

RESPONSES = {**NOT_FOUND, **INVALID, **CORRUPT}


def _check_count(n: int, limit: int, field: str) -> None:
    if n > limit:
        raise compute.InvalidRequest(
            f"{n} points in one request; this store answers at most {limit} (MM_STORE_MAX_POINTS)",
            loc=("body", field),
        )


@router.post("/{name}/evaluate", response_model=EvaluateResponse, responses={**RESPONSES, **BODY})
def evaluate(
    name: NamePath,
    body: EvaluateRequest,
    session: SessionDep,
    state: StateDep,
    settings: SettingsDep,
    version: VersionQuery = None,
) -> EvaluateResponse:
    """Postures at latent points (the UKR mapping f(x), ``inverse_transform``)."""
    _check_count(len(body.latent), settings.max_points, "latent")
    row = _row(session, name, version)
    model = state.model_for(session, row)
    postures = compute.evaluate(model, body.latent)
    return EvaluateResponse(name=name, version=row.version, postures=postures.tolist())


@router.post("/{name}/project", response_model=ProjectResponse, responses={**RESPONSES, **BODY})
def project(
    name: NamePath,
    body: ProjectRequest,
    session: SessionDep,
    state: StateDep,
    settings: SettingsDep,
    version: VersionQuery = None,
) -> ProjectResponse:
    """Latent points of postures (``transform``) and each posture's reconstruction error."""
    _check_count(len(body.postures), settings.max_points, "postures")
    row = _row(session, name, version)
    model = state.model_for(session, row)
    latent, residuals = compute.project(model, body.postures)
    return ProjectResponse(
        name=name, version=row.version, latent=latent.tolist(), residuals=residuals.tolist()
    )


@router.get(
    "/{name}/trajectory",
    response_model=Trajectory,
    responses={**RESPONSES, 409: error("the latent space is not (time, radius)")},
)
def trajectory(
    name: NamePath,
    session: SessionDep,
    state: StateDep,
    settings: SettingsDep,
    radius: Annotated[
        float | None,
        Query(
            ge=-1e6,
            le=1e6,
            allow_inf_nan=False,
            description="latent dim 1, the cap radius [cm]; required for a 2-D manifold",
        ),
    ] = None,
    steps: Annotated[int, Query(ge=2, le=MAX_STEPS, description="number of postures")] = 100,
    version: VersionQuery = None,
) -> Trajectory:
    """Postures along the time dimension (dim 0) at a fixed radius: one movement cycle.

    Bounded time: phases 0..1 inclusive over the latent extent of dim 0. Periodic time:
    phases k/steps (one period, the next step is phase 0). The radius [cm] is mapped to
    latent dim 1 by the manifold's radius map (the identity for the paper's method).
    """
    if steps > settings.max_steps:
        raise compute.InvalidRequest(
            f"steps={steps}; this store answers at most {settings.max_steps} (MM_STORE_MAX_STEPS)",
            loc=("query", "steps"),
        )
    row = _row(session, name, version)
    model = state.model_for(session, row)
    sweep = compute.trajectory(model, radius=radius, steps=steps)
    return Trajectory(
        name=name,
        version=row.version,
        radius=radius,
        periodic=compute.time_period(model.ukr) is not None,
        phase=sweep.phase.tolist(),
        time=sweep.latent[:, 0].tolist(),
        latent=sweep.latent.tolist(),
        postures=sweep.postures.tolist(),
    )
