"""The store's ``/live`` page over real HTTP (uvicorn) with real physics on a real router:
the page and its assets, the status, frames of the moving state stream, the event stream;
without a bus a 503 that says why. (The page in a browser: tests/services/viewer.)"""

from __future__ import annotations

import json
import os

import httpx
import pytest

from services.store.settings import StoreSettings
from shared.bus import open_session
from shared.liveview import LiveView
from tests.services.store.helpers import live_store
from tests.utils import python_module

HAND = "lvstore"


@pytest.mark.slow
def test_the_store_serves_the_live_view(router: str, tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_BUS_CONNECT=router,
        MM_BUS_INSTANCE="store-live-test",
        MM_PHYSICS_HAND=HAND,
        MM_PHYSICS_CLOCK="realtime",
        MM_PHYSICS_WATCHDOG_S="0",
    )
    settings = StoreSettings(
        database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", bus=True, live_hand=HAND
    )
    with (
        python_module("services.physics", env=env) as physics,
        open_session() as session,
        live_store(settings, bus=session) as store,
        store.client() as c,
    ):
        physics.wait_for_line("physics ready", timeout=60)
        page = c.get("/live")
        assert page.status_code == 200 and "/live/static/live.js" in page.text
        assert "href='/live'" in c.get("/").text
        js = c.get("/live/static/live.js")
        assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
        assert c.get("/live/static/secret.txt").status_code == 404
        assert not any(p.startswith("/live") for p in c.get("/openapi.json").json()["paths"])

        status = c.get("/live/status").json()
        assert status["task"] == "cap-turning" and len(status["joint_names"]) == 24
        assert status["progress_name"] == "cap_angle"

        first = c.get("/live/frame.jpg", timeout=30)
        assert first.status_code == 200, first.text
        assert first.headers["content-type"] == "image/jpeg" and first.content[:2] == b"\xff\xd8"
        seq, t = int(first.headers["x-frame-seq"]), float(first.headers["x-state-time"])
        second = c.get("/live/frame.jpg", params={"after": seq}, timeout=30)
        assert int(second.headers["x-frame-seq"]) > seq
        assert float(second.headers["x-state-time"]) > t  # physics runs: a newer state
        assert c.get("/live/frame.jpg", params={"after": -1}).status_code == 422

        with c.stream("GET", "/live/events", timeout=30) as events:
            assert events.headers["content-type"].startswith("text/event-stream")
            lines = events.iter_lines()
            data = next(line for line in lines if line.startswith("data: "))
        states = json.loads(data.removeprefix("data: "))
        assert states and len(states[0]["q"]) == 24 and "t" in states[0]

        # an unknown camera: no frame, the reason in the status, the view keeps going
        with LiveView(session, HAND, camera="nope") as view:
            assert view.frame(timeout_s=10) is None
            error = view.status().error
            assert error is not None and "unknown camera 'nope'" in error and "closeup" in error
            assert view.states_since(0)[1], "the plots' states still arrive"
        assert physics.alive(), physics.output[-2000:]


def test_without_a_bus_the_live_view_says_why(tmp_path) -> None:
    settings = StoreSettings(database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", bus=False)
    with live_store(settings) as store, httpx.Client(base_url=store.url) as c:
        assert c.get("/live").status_code == 200  # the page loads and shows the reason
        for path in ("/live/status", "/live/frame.jpg", "/live/events"):
            r = c.get(path)
            assert r.status_code == 503 and "MM_STORE_BUS=false" in r.json()["detail"], path
