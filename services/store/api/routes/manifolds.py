"""``/manifolds``: list, upload, read (JSON or the model file) and delete versions."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Header, HTTPException, Path, Query, Request, Response, status
from fastapi.responses import JSONResponse

from services.store import compute, crud
from services.store.api.common import (
    BODY,
    CORRUPT,
    INVALID,
    NOT_FOUND,
    WRITE,
    NamePath,
    VersionQuery,
    error,
    version_or_404,
)
from services.store.api.deps import SessionDep, SettingsDep, StateDep, Writer
from services.store.models import ManifoldVersion
from services.store.schemas import (
    ManifoldCreate,
    ManifoldCreated,
    ManifoldDetail,
    ManifoldPage,
    ManifoldSummary,
    ModelDocument,
    VersionDeleted,
)
from shared import keys

log = logging.getLogger("mm.store")
router = APIRouter(prefix="/manifolds", tags=["manifolds"])

OCTET = "application/octet-stream"


def summary(row: ManifoldVersion, versions: list[int]) -> ManifoldSummary:
    return ManifoldSummary(
        name=row.manifold.name,
        version=row.version,
        versions=versions,
        task=row.task,
        method=row.method,
        n_samples=row.n_samples,
        latent_dim=row.latent_dim,
        posture_dim=row.posture_dim,
        metrics=row.metrics,
        created_at=row.created_at,
    )


@router.get("", response_model=ManifoldPage, responses=INVALID)
def list_manifolds(
    session: SessionDep,
    task: Annotated[
        str | None,
        Query(pattern=keys.MANIFOLD_NAME_PATTERN, max_length=64, description="only this task"),
    ] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> ManifoldPage:
    """The latest version of every manifold, by name, paged."""
    rows, total = crud.list_latest(session, task=task, offset=offset, limit=limit)
    return ManifoldPage(
        items=[summary(r, v) for r, v in rows], total=total, offset=offset, limit=limit
    )


IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.:\-]{0,127}$",
        description="a key of the client's choosing (a UUID, say), stored with the version "
        "and unique per manifold name: an upload retried with the same key and body gets "
        "the version stored the first time (200) instead of a second one",
        examples=["2f1c6a0e-5d3b-4c1e-9a7e-0b8f3d2c1a90"],
    ),
]


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=ManifoldCreated,
    responses={
        200: {
            "model": ManifoldCreated,
            "description": "a retry: the version already stored under this Idempotency-Key "
            "(header `Idempotent-Replayed: true`); nothing new is stored",
        },
        409: error("this Idempotency-Key already stored a version with a different body"),
        **WRITE,
        **BODY,
    },
    dependencies=[Writer],
)
def upload(
    body: ManifoldCreate,
    session: SessionDep,
    state: StateDep,
    settings: SettingsDep,
    response: Response,
    idempotency_key: IdempotencyKey = None,
) -> ManifoldCreated:
    """Store a fitted model as the next version of ``name`` and announce it on Zenoh."""
    state.require_database()
    try:
        parsed = compute.parse_model_document(
            body.model.model_dump(exclude_unset=True), max_samples=settings.max_samples
        )
    except compute.InvalidRequest as exc:
        raise compute.InvalidRequest(str(exc), loc=("body", "model")) from None
    new = crud.NewVersion(
        task=body.task,
        method=body.method,
        hyperparams=parsed.hyperparams,
        model_meta=parsed.meta,
        metrics=dict(body.metrics),
        sequence_ids=parsed.sequence_ids,
        latent=parsed.latent,
        postures=parsed.postures,
    )
    try:
        done = crud.upload_version(
            session,
            name=body.name,
            new=new,
            idempotency_key=idempotency_key,
            request_sha256=crud.checksum(body.model_dump_json().encode()),
            commit_delay_s=settings.test_commit_delay_s,
        )
    except crud.IdempotencyConflict as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, str(exc)) from None
    row = done.row
    if done.created:
        log.info("stored %s v%d (%d samples)", body.name, row.version, row.n_samples)
        state.remember(body.name, row.version, parsed.loaded)
        state.announce(row)
    else:
        log.info("upload retried with Idempotency-Key %s: %s v%d", idempotency_key, body.name,
                 row.version)  # fmt: skip
        response.status_code = status.HTTP_200_OK
        response.headers["Idempotent-Replayed"] = "true"
    return ManifoldCreated(
        name=body.name,
        version=row.version,
        task=row.task,
        method=row.method,
        created_at=row.created_at,
    )


def _wants_octet(request: Request) -> bool:
    """True when ``Accept`` prefers application/octet-stream over JSON."""
    best: dict[str, float] = {}
    for part in request.headers.get("accept", "").split(","):
        media, _, params = part.strip().partition(";")
        q = 1.0
        for p in params.split(";"):
            key, _, value = p.strip().partition("=")
            if key == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        best[media.strip().lower()] = max(q, best.get(media.strip().lower(), 0.0))
    octet = best.get(OCTET, 0.0)
    json_q = max(best.get("application/json", 0.0), best.get("application/*", 0.0))
    return octet > 0 and octet > json_q


@router.get(
    "/{name}",
    response_model=ManifoldDetail,
    responses={
        200: {
            "description": "the version as JSON, or with `Accept: application/octet-stream` "
            "the serialised model file (UKR.to_bytes(), .npz)",
            "content": {OCTET: {"schema": {"type": "string", "format": "binary"}}},
        },
        **NOT_FOUND,
        **INVALID,
        **CORRUPT,
    },
)
def get_manifold(
    name: NamePath,
    request: Request,
    session: SessionDep,
    state: StateDep,
    version: VersionQuery = None,
    arrays: Annotated[bool, Query(description="include the latent and posture arrays")] = True,
) -> ManifoldDetail | Response:
    """A version (the latest by default) with its arrays, or the model file."""
    row = version_or_404(session, name, version)
    if _wants_octet(request):
        loaded = state.model_for(session, row)
        return Response(
            loaded.ukr.to_bytes(),
            media_type=OCTET,
            headers={"Content-Disposition": f'attachment; filename="{name}-v{row.version}.npz"'},
        )
    stored, loaded = state.verified(session, row)  # checksums verified on every read
    lo, hi = compute.latent_extent(loaded.ukr)
    versions = crud.list_version_numbers(session, manifold_id=row.manifold_id)
    return ManifoldDetail(
        **summary(row, versions).model_dump(),
        hyperparams=row.hyperparams,
        sequence_ids=row.sequence_ids or None,
        latent_min=lo.tolist(),
        latent_max=hi.tolist(),
        periodic=compute.time_period(loaded.ukr) is not None,
        radius_range_cm=compute.radius_range(loaded),
        checksums=crud.checksums(session, row=row),
        latent=stored["latent"].tolist() if arrays else None,
        postures=stored["postures"].tolist() if arrays else None,
    )


@router.get(
    "/{name}/document",
    response_model=ModelDocument,
    responses={**NOT_FOUND, **INVALID, **CORRUPT},
)
def get_document(name: NamePath, session: SessionDep, version: VersionQuery = None) -> JSONResponse:
    """The model document exactly as it was uploaded (a Manifold's conventions included),
    rebuilt from the stored rows and the checksum-verified arrays."""
    row = version_or_404(session, name, version)
    stored = crud.load_arrays(session, row=row)
    return JSONResponse(
        compute.document(
            meta=row.model_meta,
            hyperparams=row.hyperparams,
            latent=stored["latent"],
            postures=stored["postures"],
            sequence_ids=row.sequence_ids or None,
        )
    )


@router.delete(
    "/{name}/versions/{version}",
    response_model=VersionDeleted,
    responses={**NOT_FOUND, **WRITE, **INVALID},
    dependencies=[Writer],
)
def delete_version(
    name: NamePath,
    version: Annotated[int, Path(ge=1, le=2**31 - 1, description="version number")],
    session: SessionDep,
    state: StateDep,
) -> VersionDeleted:
    """Delete one version; its number is never given to another upload."""
    state.require_database()
    if not crud.delete_version(session, name=name, version=version):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no version {version} of manifold {name!r}")
    state.forget(name, version)
    log.info("deleted %s v%d", name, version)
    return VersionDeleted(name=name, version=version)
