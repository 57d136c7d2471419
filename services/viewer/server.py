"""Run the viewer: a Zenoh session, the live view and uvicorn until SIGINT/SIGTERM."""

from __future__ import annotations

import logging
import socket

import uvicorn

from services.viewer.app import create_app, make_view
from services.viewer.settings import ViewerSettings
from shared.bus import declare_alive, open_session_or_fail
from shared.settings import BusSettings

log = logging.getLogger("mm.viewer")


class _Server(uvicorn.Server):
    """Prints one ``viewer ready http://host:port/live`` line once the socket listens."""

    def __init__(self, config: uvicorn.Config, settings: ViewerSettings) -> None:
        super().__init__(config)
        self.settings = settings

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if self.started and not self.should_exit and self.servers:
            port = self.servers[0].sockets[0].getsockname()[1]
            print(f"viewer ready http://{self.settings.host}:{port}/live", flush=True)


def serve(settings: ViewerSettings, bus: BusSettings) -> int:
    with open_session_or_fail(bus) as session, make_view(session, settings) as view:
        app = create_app(view, settings)
        config = uvicorn.Config(
            app,
            host=settings.host,
            port=settings.port,
            log_level=settings.log_level,
            access_log=False,
            timeout_graceful_shutdown=2,
        )
        server = _Server(config, settings)
        token = declare_alive(session, "viewer", bus.instance)
        try:
            server.run()
        finally:
            token.undeclare()
        return 0 if server.started else 1
