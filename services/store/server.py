"""Serving the app with uvicorn; liveliness is declared once the socket listens."""

from __future__ import annotations

import logging
import signal
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import uvicorn
from fastapi import FastAPI

from services.store.settings import StoreSettings

log = logging.getLogger("mm.store")

HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StoreServer(uvicorn.Server):
    """A uvicorn server that declares ``mm/alive/store/<instance>`` once it is serving."""

    def __init__(self, app: FastAPI, settings: StoreSettings, instance: str = "main", **kw: Any):
        config = uvicorn.Config(
            app,
            host=settings.host,
            port=settings.port,
            log_level=kw.pop("log_level", settings.log_level),
            access_log=kw.pop("access_log", False),
            timeout_graceful_shutdown=5,
            **kw,
        )
        super().__init__(config)
        self.app = app
        self.settings = settings
        self.instance = instance

    @contextmanager
    def capture_signals(self) -> Iterator[None]:
        """SIGINT/SIGTERM stop the server; unlike uvicorn's, the signal is not re-raised
        afterwards, so ``__main__`` closes the Zenoh session and exits with 0."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {sig: signal.signal(sig, self.handle_exit) for sig in HANDLED_SIGNALS}
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        if not self.started or self.should_exit:
            return
        state = self.app.state.store
        if state.bus is not None:
            from shared.bus import declare_alive

            state.alive_token = declare_alive(state.bus, "store", self.instance)
        port = self.servers[0].sockets[0].getsockname()[1] if self.servers else self.config.port
        self.bound_port = port
        # One flushed line that launchers and tests wait for.
        print(f"store ready http://{self.settings.host}:{port}", flush=True)
