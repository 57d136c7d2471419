"""``python -m services.store``: serve the store with uvicorn (MM_STORE_HOST, MM_STORE_PORT)."""

from __future__ import annotations

import logging
import sys
from contextlib import nullcontext

from services.store.app import create_app
from services.store.server import StoreServer
from services.store.settings import StoreSettings
from shared.settings import BusSettings, load_or_fail


def main() -> int:
    settings = load_or_fail(StoreSettings)
    bus_settings = load_or_fail(BusSettings) if settings.bus else None
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    session_cm = nullcontext(None)
    if bus_settings is not None:
        from shared.bus import open_session_or_fail

        session_cm = open_session_or_fail(bus_settings)
    with session_cm as session:
        app = create_app(settings, bus=session)
        server = StoreServer(
            app, settings, instance=bus_settings.instance if bus_settings else "main"
        )
        server.run()
        return 0 if server.started else 1


if __name__ == "__main__":
    raise SystemExit(main())
