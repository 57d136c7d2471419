"""``create_app()``: the viewer's FastAPI application (the live router and a redirect)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.responses import RedirectResponse

from services.viewer.settings import ViewerSettings
from shared.liveview import LiveView
from shared.liveview.http import live_router


def make_view(session: Any, settings: ViewerSettings) -> LiveView:
    return LiveView(
        session,
        settings.hand,
        fps=settings.fps,
        size=(settings.width, settings.height),
        camera=settings.camera,
    )


def create_app(view: LiveView, settings: ViewerSettings) -> FastAPI:
    """The application serving ``view`` (started and closed by the caller)."""
    app = FastAPI(title="Manipulation manifolds: live view", version="1")
    app.include_router(live_router(lambda: view, title=f"Live view: hand {settings.hand}"))

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/live")

    return app
