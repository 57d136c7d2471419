"""``python -m services.store``: serve the store with uvicorn (MM_STORE_HOST, MM_STORE_PORT)."""

from __future__ import annotations

import logging
import sys
from contextlib import nullcontext

from services.store.app import create_app
from services.store.server import StoreServer
from services.store.settings import StoreSettings
from shared.settings import BusSettings, SettingsError, fail, load


def main() -> int:
    try:
        settings = load(StoreSettings)
        bus_settings = load(BusSettings) if settings.bus else None
    except SettingsError as exc:
        fail(str(exc))
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    session_cm = nullcontext(None)
    if bus_settings is not None:
        from shared.bus import BusError, open_session

        try:
            session_cm = open_session(bus_settings)
        except BusError as exc:
            fail(str(exc))
    with session_cm as session:
        app = create_app(settings, bus=session)
        server = StoreServer(
            app, settings, instance=bus_settings.instance if bus_settings else "main"
        )
        server.run()
        return 0 if server.started else 1


if __name__ == "__main__":
    raise SystemExit(main())
