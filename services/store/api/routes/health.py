"""``GET /healthz``: the database answers (and whether the bus is on)."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status
from sqlalchemy.exc import SQLAlchemyError

from services.store import crud
from services.store.api.common import error
from services.store.api.deps import SessionDep, StateDep
from services.store.schemas import Health

router = APIRouter(tags=["health"])


@router.get(
    "/healthz",
    response_model=Health,
    responses={
        503: error(
            "the database does not answer, or is not the one opened at start-up "
            "(SQLite: the file was deleted or replaced; PostgreSQL: another database)"
        )
    },
)
def healthz(session: SessionDep, state: StateDep) -> Health:
    problem = state.database_problem()
    if problem is not None:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"database unavailable: {problem}")
    try:
        count = crud.count_manifolds(session)
    except SQLAlchemyError as exc:
        raise HTTPException(
            status.HTTP_503_SERVICE_UNAVAILABLE, f"database unavailable: {type(exc).__name__}"
        ) from None
    return Health(
        status="ok",
        database=state.engine.dialect.name,
        bus="connected" if state.bus is not None else "disabled",
        manifolds=count,
    )
