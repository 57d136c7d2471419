"""Announcements and liveliness on a real Zenoh router, seen by a plain zenoh subscriber."""

from __future__ import annotations

import json
import os
import queue
import sys

import zenoh

from services.store.settings import StoreSettings
from shared import keys
from shared.bus import open_session, wait_alive
from shared.messages import ManifoldAnnouncement
from tests.services.store.helpers import live_store, make_document, upload_body
from tests.utils import Proc, free_port


def test_new_version_is_announced_after_commit(router: str, tmp_path) -> None:
    settings = StoreSettings(database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", bus=True)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([router]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    received: queue.Queue = queue.Queue()
    with zenoh.open(conf) as plain, live_store(settings) as store:
        sub = plain.declare_subscriber(
            keys.STORE_MANIFOLDS_ALL,
            lambda s: received.put((str(s.key_expr), s.payload.to_bytes())),
        )
        with store.client() as c:
            assert c.get("/healthz").json()["bus"] == "connected"
            first = c.post("/manifolds", json=upload_body("announced", make_document())).json()
            key, payload = received.get(timeout=10)
            assert key == "mm/store/manifolds/announced"
            message = ManifoldAnnouncement.decode(payload)
            assert message == ManifoldAnnouncement(
                name="announced", version=first["version"], task="cap-turning", method="paper"
            )
            # The announced version is already readable (published after the commit).
            assert (
                c.get("/manifolds/announced", params={"version": message.version}).status_code
                == 200
            )
            # A rejected upload announces nothing.
            assert c.post("/manifolds", json=upload_body("announced", {})).status_code == 422
            c.post(
                "/manifolds", json=upload_body("announced", make_document(), method="structured")
            )
            key, payload = received.get(timeout=10)
            assert ManifoldAnnouncement.decode(payload).version == first["version"] + 1
            assert received.empty()
        sub.undeclare()


def _store_env(tmp_path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_STORE_DATABASE_URL=f"sqlite:///{tmp_path / 'store.sqlite3'}",
        MM_STORE_PORT=str(free_port()),
    )
    env.update(extra)
    return env


def test_service_declares_liveliness_once_serving(router: str, tmp_path) -> None:
    env = _store_env(tmp_path, MM_BUS_CONNECT=router, MM_BUS_INSTANCE="t1")
    with Proc([sys.executable, "-m", "services.store"], env=env, name="store") as proc:
        proc.wait_for_line("store ready", timeout=60)
        with open_session() as session:
            assert wait_alive(session, "store", "t1", timeout_s=10)
        proc.stop()
        assert proc.proc.returncode == 0, proc.output


def test_unreachable_bus_fails_with_one_clear_line(tmp_path) -> None:
    dead = f"tcp/127.0.0.1:{free_port()}"
    env = _store_env(tmp_path, MM_BUS_CONNECT=dead, MM_BUS_CONNECT_TIMEOUT_MS="300")
    with Proc([sys.executable, "-m", "services.store"], env=env, name="store") as proc:
        proc.proc.wait(timeout=60)
    lines = [line for line in proc.lines if line.strip()]
    assert proc.proc.returncode == 2
    assert lines[-1].startswith("error: cannot reach the Zenoh router at MM_BUS_CONNECT="), (
        proc.output
    )
    assert "Traceback" not in proc.output


def test_bad_setting_fails_with_one_clear_line(tmp_path) -> None:
    env = _store_env(tmp_path, MM_STORE_PORT="99999", MM_STORE_BUS="false")
    with Proc([sys.executable, "-m", "services.store"], env=env, name="store") as proc:
        proc.proc.wait(timeout=60)
    assert proc.proc.returncode == 2
    assert proc.lines[-1].startswith("error: invalid setting MM_STORE_PORT"), proc.output
