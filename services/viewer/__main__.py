"""``python -m services.viewer``: the live view on MM_VIEWER_HOST:MM_VIEWER_PORT (/live)."""

from __future__ import annotations

import logging
import sys

from services.viewer.server import serve
from services.viewer.settings import ViewerSettings
from shared.settings import BusSettings, load_or_fail


def main() -> int:
    settings = load_or_fail(ViewerSettings)
    logging.basicConfig(
        level=settings.log_level.upper(),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    return serve(settings, load_or_fail(BusSettings))


if __name__ == "__main__":
    raise SystemExit(main())
