"""``create_app()``: the store's FastAPI application.

The lifespan owns the database engine (migrated to the latest revision at
start-up) and, when ``MM_STORE_BUS`` is on, the Zenoh session used for
announcements (unless the caller passes one in, as ``__main__`` does).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, HTTPException, Request, status
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import SQLAlchemyError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.store import compute, crud, figures
from services.store.api.routes import figures as figure_routes
from services.store.api.routes import health, manifolds, operations, pages
from services.store.db import create_db_engine, database_identity, upgrade
from services.store.schemas import CorruptData
from services.store.settings import StoreSettings, get_settings
from services.store.state import StoreState
from shared.liveview.http import live_router

log = logging.getLogger("mm.store")

DESCRIPTION = """Versioned manipulation manifolds (UKR models) of the
Manipulation Manifolds project. Latent dim 0 is time, dim 1 the cap radius [cm].
Reads are open; writes need `Authorization: Bearer <MM_STORE_TOKEN>` when the store has a token.
See docs/store.md."""


def create_app(settings: StoreSettings | None = None, *, bus: Any | None = None) -> FastAPI:
    """The application; ``bus`` is an open Zenoh session to use instead of opening one."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = create_db_engine(str(settings.database_url))
        own_bus = None
        try:
            if settings.migrate:
                upgrade(engine)
            session = bus
            if session is None and settings.bus:
                from shared.bus import open_session

                session = own_bus = open_session()
            app.state.store = StoreState(
                settings=settings, engine=engine, bus=session, identity=_identity(engine)
            )
            log.info(
                "store on %s (bus %s)",
                engine.url.render_as_string(hide_password=True),
                "on" if session is not None else "off",
            )
            yield
        finally:
            state = getattr(app.state, "store", None)
            if state is not None:
                state.close_live_view()
            if state is not None and state.alive_token is not None:
                state.alive_token.undeclare()
                state.alive_token = None
            if own_bus is not None:
                own_bus.close()
            engine.dispose()

    app = FastAPI(
        title="Manipulation manifolds store",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    for module in (health, pages, manifolds, operations, figure_routes):
        app.include_router(module.router)
    app.include_router(
        live_router(
            lambda: app.state.store.live_view(),
            title="Manipulation manifolds: live view",
            include_in_schema=False,  # a browser page (docs/viewer.md), not the store's API
        )
    )
    _install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    _install_openapi(app, with_auth=settings.token_value is not None)
    return app


def _identity(engine: Any) -> tuple | None:
    """The database's identity at start-up (``/healthz`` and writes compare against it)."""
    try:
        with engine.connect():  # a new SQLite file exists once connected
            pass
        return database_identity(engine)
    except Exception as exc:  # noqa: BLE001 - not fatal here: /healthz reports it
        log.warning("cannot identify the database at start-up: %s", exc)
        return None


# --- errors -----------------------------------------------------------------------
def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        headers = dict(exc.headers or {})
        if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
            # Starlette lists only the first route's methods; a path may have several.
            methods: set[str] = set()
            for route in app.router.routes:
                match, _ = route.matches({**request.scope, "method": "__none__"})
                if match != Match.NONE:
                    methods |= set(getattr(route, "methods", None) or ())
            headers["Allow"] = ", ".join(sorted(methods))
        return await http_exception_handler(
            request, StarletteHTTPException(exc.status_code, exc.detail, headers)
        )

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # Only type/loc/msg: echoing the input (a NaN, say) could not be serialised.
        detail = [
            {
                "type": str(err.get("type", "value_error")),
                "loc": [p if isinstance(p, int) else str(p) for p in err.get("loc", ())],
                "msg": str(err.get("msg", "invalid")),
            }
            for err in exc.errors()[:20]
        ]
        return JSONResponse({"detail": detail}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(compute.InvalidRequest)
    async def input_error(_request: Request, exc: compute.InvalidRequest) -> JSONResponse:
        detail = [{"type": "value_error", "loc": list(exc.loc), "msg": str(exc)}]
        return JSONResponse({"detail": detail}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)

    @app.exception_handler(compute.Unsupported)
    async def unsupported(_request: Request, exc: compute.Unsupported) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_409_CONFLICT)

    @app.exception_handler(figures.FigureUnavailable)
    async def unavailable(_request: Request, exc: figures.FigureUnavailable) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_503_SERVICE_UNAVAILABLE)

    @app.exception_handler(crud.CorruptArrayError)
    async def corrupt(request: Request, exc: crud.CorruptArrayError) -> JSONResponse:
        log.error("corrupt: %s %s: %s", request.method, request.url.path, exc)
        body = CorruptData(
            detail=f"corrupted data, not served: {exc}",
            error="corrupted_data",
            name=exc.name,
            version=exc.version,
            array=exc.array,
        )
        return JSONResponse(body.model_dump(), status_code=status.HTTP_500_INTERNAL_SERVER_ERROR)

    @app.exception_handler(SQLAlchemyError)
    async def database_error(request: Request, exc: SQLAlchemyError) -> JSONResponse:
        # A malformed database file or a lost server: one line in the log, a JSON answer.
        first = str(getattr(exc, "orig", None) or exc).splitlines()[0][:200]
        log.error("database error: %s %s: %s: %s", request.method, request.url.path,
                  type(exc).__name__, first)  # fmt: skip
        body = CorruptData(detail=f"database error: {type(exc).__name__}: {first}",
                           error="database_error")  # fmt: skip
        return JSONResponse(body.model_dump(), status_code=status.HTTP_500_INTERNAL_SERVER_ERROR)


# --- OpenAPI ---------------------------------------------------------------------------
def _install_openapi(app: FastAPI, *, with_auth: bool) -> None:
    """Declare bearer auth on the writes only when this store has a token."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title,
                version=app.version,
                description=app.description,
                routes=app.routes,
            )
            _add_links(schema)
            if not with_auth:
                schema.get("components", {}).pop("securitySchemes", None)
                for item in schema.get("paths", {}).values():
                    for operation in item.values():
                        operation.pop("security", None)
                        operation.get("responses", {}).pop("401", None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


#: Operations on one version, reached from an answer that names it (OpenAPI links, so
#: that clients and schemathesis' stateful phase can follow create -> read/compute/figures).
VERSION_OPERATIONS = {
    "GetVersion": ("GET", "/manifolds/{name}"),
    "GetDocument": ("GET", "/manifolds/{name}/document"),
    "Evaluate": ("POST", "/manifolds/{name}/evaluate"),
    "Project": ("POST", "/manifolds/{name}/project"),
    "Trajectory": ("GET", "/manifolds/{name}/trajectory"),
    "LatentFigure": ("GET", "/manifolds/{name}/figures/latent.png"),
    "GridFigure": ("GET", "/manifolds/{name}/figures/grid.png"),
}
DELETE_VERSION = ("DELETE", "/manifolds/{name}/versions/{version}")


def _add_links(schema: dict[str, Any]) -> None:
    """Links from the answers that name a version to every operation on it."""
    paths = schema.get("paths", {})

    def op_id(method: str, path: str) -> str | None:
        return paths.get(path, {}).get(method.lower(), {}).get("operationId")

    def links(pointer: str, *, delete: bool) -> dict[str, Any]:
        name, version = f"$response.body#{pointer}/name", f"$response.body#{pointer}/version"
        out = {}
        for link, (method, path) in VERSION_OPERATIONS.items():
            if (target := op_id(method, path)) is not None:
                out[link] = {
                    "operationId": target,
                    "parameters": {"path.name": name, "query.version": version},
                    "description": f"{method} {path} of the version in this answer",
                }
        if delete and (target := op_id(*DELETE_VERSION)) is not None:
            out["DeleteVersion"] = {
                "operationId": target,
                "parameters": {"path.name": name, "path.version": version},
                "description": "delete the version in this answer",
            }
        return out

    sources = {
        ("post", "/manifolds"): [("201", "", True), ("200", "", True)],
        ("get", "/manifolds"): [("200", "/items/0", False)],
        ("get", "/manifolds/{name}"): [("200", "", False)],
    }
    for (method, path), answers in sources.items():
        responses = paths.get(path, {}).get(method, {}).get("responses", {})
        for code, pointer, delete in answers:
            if code in responses:
                responses[code]["links"] = links(pointer, delete=delete)


# --- request size ---------------------------------------------------------------------
class BodySizeLimit:
    """Answer 413 to a body larger than ``max_bytes`` (by Content-Length or as it streams)."""

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for key, value in scope.get("headers", []):
            if key == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await _drain(receive)
                    await self._reject(send)
                    return
        received = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    if message.get("more_body"):
                        await _drain(receive)
                    # An HTTPException passes through FastAPI's body parsing as it is.
                    raise HTTPException(
                        status.HTTP_413_CONTENT_TOO_LARGE,
                        f"request body larger than {self.max_bytes} bytes",
                    )
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except HTTPException as exc:
            if exc.status_code != status.HTTP_413_CONTENT_TOO_LARGE or started:
                raise
            await self._reject(send)

    async def _reject(self, send: Send) -> None:
        body = f'{{"detail":"request body larger than {self.max_bytes} bytes"}}'.encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


async def _drain(receive: Receive, limit: int = 1 << 30) -> None:
    """Read and drop the rest of a refused body, so that the client sees the 413.

    (Closing with unread data would reset the connection before the answer arrives.)
    """
    total = 0
    while total < limit:
        message = await receive()
        if message["type"] != "http.request":
            return
        total += len(message.get("body", b""))
        if not message.get("more_body", False):
            return
