"""``/manifolds/{name}/figures/latent.png`` (Fig. 3) and ``grid.png`` (Fig. 4), cached per version."""

from __future__ import annotations

from fastapi import APIRouter, Response

from services.store import figures
from services.store.api.common import CORRUPT, INVALID, NOT_FOUND, NamePath, VersionQuery, error
from services.store.api.common import version_or_404 as _row
from services.store.api.deps import SessionDep, StateDep

router = APIRouter(prefix="/manifolds", tags=["figures"])

PNG = {200: {"content": {"image/png": {}}, "description": "a PNG image"}}


def _png(data: bytes) -> Response:
    return Response(
        data,
        media_type="image/png",
        headers={"Cache-Control": "public, max-age=86400"},
    )


@router.get(
    "/{name}/figures/latent.png",
    response_class=Response,
    responses={**PNG, **NOT_FOUND, **INVALID, **CORRUPT},
)
def latent_png(
    name: NamePath, session: SessionDep, state: StateDep, version: VersionQuery = None
) -> Response:
    """The latent parameters: time horizontal, radius vertical, one colour per sequence."""
    row = _row(session, name, version)
    model = state.model_for(session, row)
    title = f"{name} v{row.version}: latent parameters ({row.method})"
    data = state.figures.get_or_build(
        (name, row.version, "latent"), lambda: figures.latent_png(model, title=title)
    )
    return _png(data)


@router.get(
    "/{name}/figures/grid.png",
    response_class=Response,
    responses={
        **PNG,
        **NOT_FOUND,
        **INVALID,
        **CORRUPT,
        409: error("the manifold is not a 2-D (time, radius) manifold of 24-D hand postures"),
        503: error("the MuJoCo hand cannot be rendered on this machine"),
    },
)
def grid_png(
    name: NamePath, session: SessionDep, state: StateDep, version: VersionQuery = None
) -> Response:
    """Hand postures over a regular grid: t = 0..100% in columns, radii (with intermediate) in rows."""
    row = _row(session, name, version)
    model = state.model_for(session, row)
    title = f"{name} v{row.version}: postures over time x radius ({row.method})"
    data = state.figures.get_or_build(
        (name, row.version, "grid"), lambda: figures.grid_png(model, title=title)
    )
    return _png(data)
