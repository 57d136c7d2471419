"""Helpers shared by the routes: parameters, lookups and the documented error answers."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import HTTPException, Path, Query, status
from sqlalchemy.orm import Session

from services.store import crud
from services.store.models import ManifoldVersion
from services.store.schemas import CorruptData, ErrorDetail, ValidationErrorBody
from shared import keys

NamePath = Annotated[
    str,
    Path(
        pattern=keys.MANIFOLD_NAME_PATTERN,
        max_length=64,
        description="manifold name ([A-Za-z0-9][A-Za-z0-9_.-]*, at most 64 characters)",
        examples=["cap-turning"],
    ),
]
VersionQuery = Annotated[
    int | None,
    Query(ge=1, le=2**31 - 1, description="a version number; default: the latest"),
]


def error(description: str, model: type = ErrorDetail) -> dict[str, Any]:
    return {"model": model, "description": description}


NOT_FOUND = {404: error("no manifold of that name, or no such version")}
INVALID = {422: error("invalid request (the input is never echoed)", ValidationErrorBody)}
BODY = {
    400: error("the body could not be parsed (not UTF-8 JSON)"),
    413: error("request body larger than MM_STORE_MAX_BODY_BYTES"),
    **INVALID,
}
CORRUPT = {
    500: error(
        "a stored array fails its checksum (error 'corrupted_data'), or the database fails "
        "(error 'database_error'): nothing is served, and the store logs the same line",
        CorruptData,
    )
}
WRITE = {
    401: error("missing or wrong bearer token (when MM_STORE_TOKEN is set)"),
    503: error("the database is not the one opened at start-up (deleted or replaced file)"),
}


def version_or_404(session: Session, name: str, version: int | None) -> ManifoldVersion:
    row = crud.get_version(session, name=name, version=version)
    if row is None:
        what = (
            f"manifold {name!r}" if version is None else f"version {version} of manifold {name!r}"
        )
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no {what}")
    return row
