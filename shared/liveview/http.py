"""The live view over HTTP: one FastAPI router that the viewer service and the store mount.

    GET /live               the page (plain HTML + one script, every asset served from here)
    GET /live/static/<f>    live.js, live.css
    GET /live/status        JSON: task, joint names and ranges, counters, the trouble if any
    GET /live/events        server-sent events: ``state`` batches of {seq, t, q, p} (p: the
                            task's progress measure: cap angle [rad], door hinge [rad])
    GET /live/frame.jpg     the newest frame (``?after=<seq>`` waits up to 2 s for a newer
                            one); headers ``X-Frame-Seq``, ``X-State-Time`` [s]; 503 + JSON
                            ``{"detail"}`` when there is none (physics absent, no GL)

``get_view`` returns the :class:`~shared.liveview.LiveView` to serve, or raises
:class:`LiveViewUnavailable` (the store without a bus, say): that is a 503 with the reason.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Callable
from html import escape
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from shared.errors import UnavailableError
from shared.liveview import LiveView

STATIC = Path(__file__).resolve().parent / "static"
_ASSETS = {"live.js": "text/javascript", "live.css": "text/css"}
EVENT_PERIOD_S = 0.1  # how often the event stream sends what arrived


class LiveViewUnavailable(UnavailableError):
    """There is no live view to serve here (and why)."""


def live_router(
    get_view: Callable[[], LiveView], *, title: str = "Live view", include_in_schema: bool = True
) -> APIRouter:
    """The routes (module docstring); ``include_in_schema=False`` keeps them out of an
    API's OpenAPI schema (the store's: they are a browser page, not its API)."""
    router = APIRouter(prefix="/live", tags=["live view"], include_in_schema=include_in_schema)

    def view_or_503() -> LiveView:
        try:
            return get_view()
        except LiveViewUnavailable as exc:
            raise HTTPException(status_code=503, detail=str(exc)) from None

    @router.get("", response_class=HTMLResponse, summary="the live page")
    def page() -> HTMLResponse:
        html = (STATIC / "live.html").read_text(encoding="utf-8")
        return HTMLResponse(html.replace("{{title}}", escape(title)))

    @router.get("/static/{name}", summary="the page's script and style")
    def asset(name: str) -> FileResponse:
        if name not in _ASSETS:
            raise HTTPException(status_code=404, detail=f"no asset {name!r}")
        return FileResponse(STATIC / name, media_type=_ASSETS[name])

    @router.get("/status", summary="task, joints, counters")
    async def status() -> JSONResponse:
        view = view_or_503()
        return JSONResponse((await run_in_threadpool(view.status)).to_dict())

    @router.get(
        "/frame.jpg",
        summary="the newest frame",
        responses={200: {"content": {"image/jpeg": {}}}, 503: {"description": "no frame"}},
    )
    async def frame(after: Annotated[int, Query(ge=0)] = 0) -> Response:
        view = view_or_503()
        got = await run_in_threadpool(view.frame, after, 2.0)
        if got is None:
            reason = (await run_in_threadpool(view.status)).error or "no state from physics yet"
            raise HTTPException(status_code=503, detail=reason)
        return Response(
            got.jpeg,
            media_type="image/jpeg",
            headers={
                "X-Frame-Seq": str(got.seq),
                "X-State-Time": f"{got.t:.4f}",
                "Cache-Control": "no-store",
            },
        )

    @router.get(
        "/events",
        summary="server-sent events: states for the plots",
        responses={200: {"content": {"text/event-stream": {}}}},
    )
    async def events(request: Request) -> StreamingResponse:
        view = view_or_503()

        async def stream() -> AsyncIterator[str]:
            seq = 0
            yield "retry: 1000\n\n"
            while not await request.is_disconnected():
                seq, states = view.states_since(seq)
                if states:
                    yield f"event: states\ndata: {json.dumps(states, separators=(',', ':'))}\n\n"
                await asyncio.sleep(EVENT_PERIOD_S)

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
        )

    return router
