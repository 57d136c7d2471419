"""FastAPI dependencies: settings, DB session, app state and the write guard."""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from services.store.settings import StoreSettings
from services.store.state import StoreState


def get_state(request: Request) -> StoreState:
    return request.app.state.store


def get_settings(request: Request) -> StoreSettings:
    return request.app.state.settings


StateDep = Annotated[StoreState, Depends(get_state)]
SettingsDep = Annotated[StoreSettings, Depends(get_settings)]


def get_db(state: StateDep) -> Iterator[Session]:
    with state.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_db)]

bearer = HTTPBearer(
    auto_error=False,
    description="MM_STORE_TOKEN; only required for writes when the store has one",
)


def require_writer(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> None:
    """Writes need ``Authorization: Bearer <MM_STORE_TOKEN>`` when the token is set."""
    token = settings.token_value
    if token is None:
        return
    if credentials is None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "this store requires 'Authorization: Bearer <token>' for writes (MM_STORE_TOKEN)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    if not hmac.compare_digest(credentials.credentials.encode(), token.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "wrong bearer token",
            headers={"WWW-Authenticate": 'Bearer error="invalid_token"'},
        )


Writer = Depends(require_writer)
