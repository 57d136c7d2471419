"""SIGKILL the store in the middle of uploads; after a restart only complete versions exist."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sys
import threading

import httpx
import pytest
from sqlalchemy import create_engine, text

from tests.services.store.conftest import BACKENDS
from tests.services.store.helpers import make_document, upload_body
from tests.utils import Proc, free_port


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'store.sqlite3'}"
    url = request.getfixturevalue("postgres_schema_url")
    engine = create_engine(url)
    with engine.begin() as conn:
        if conn.execute(text("select to_regclass('manifolds')")).scalar():
            conn.execute(text("truncate manifolds, manifold_versions, version_arrays"))
    engine.dispose()
    return url


def _start(db_url: str, port: int, **extra: str) -> Proc:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_STORE_DATABASE_URL=db_url, MM_STORE_PORT=str(port), MM_STORE_BUS="false")
    env.update(extra)
    proc = Proc([sys.executable, "-m", "services.store"], env=env, name="store").start()
    proc.wait_for_line("store ready", timeout=60)
    return proc


def _check_only_complete_versions(db_url: str) -> dict[str, list[int]]:
    """Every version has both arrays and their checksums match; returns name -> versions."""
    engine = create_engine(db_url)
    found: dict[str, list[int]] = {}
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "select m.name, v.version, v.id, v.n_samples from manifold_versions v "
                "join manifolds m on m.id = v.manifold_id order by m.name, v.version"
            )
        ).all()
        for name, version, vid, n in rows:
            arrays = conn.execute(
                text("select role, sha256, data, shape from version_arrays where version_id = :i"),
                {"i": vid},
            ).all()
            assert sorted(a.role for a in arrays) == ["latent", "postures"]
            for a in arrays:
                assert hashlib.sha256(bytes(a.data)).hexdigest() == a.sha256
                shape = a.shape if isinstance(a.shape, list) else json.loads(a.shape)
                assert shape[0] == n
            found.setdefault(name, []).append(version)
        orphans = conn.execute(
            text(
                "select count(*) from version_arrays a left join manifold_versions v "
                "on v.id = a.version_id where v.id is null"
            )
        ).scalar()
        assert orphans == 0
        counters = dict(conn.execute(text("select name, last_version from manifolds")).all())
    engine.dispose()
    for name, versions in found.items():
        assert counters[name] == max(versions), "the version counter moved without a version"
    return found


@pytest.mark.slow
def test_kill_during_upload_leaves_only_complete_versions(db_url: str) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    big = upload_body("killed", make_document(steps=200))  # 1000 samples, ~0.5 MB of JSON
    payload = json.dumps(big).encode()

    # 1. A complete version, then a kill while the next body is still arriving.
    proc = _start(db_url, port)
    assert httpx.post(f"{url}/manifolds", json=big, timeout=60).status_code == 201
    with socket.create_connection(("127.0.0.1", port)) as sock:
        sock.sendall(
            b"POST /manifolds HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            + f"Content-Length: {len(payload)}\r\n\r\n".encode()
            + payload[: len(payload) // 2]
        )
        proc.stop(signal.SIGKILL)
    assert _check_only_complete_versions(db_url) == {"killed": [1]}

    # 2. Killed inside the upload transaction (the test-only hook holds it open).
    proc = _start(db_url, port, MM_STORE_TEST_COMMIT_DELAY_S="30")
    errors: list[BaseException] = []

    def send() -> None:
        try:
            httpx.post(f"{url}/manifolds", json=big, timeout=60)
        except httpx.HTTPError as exc:
            errors.append(exc)

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    proc.wait_for_line("test hook: holding upload of killed v2", timeout=30)
    proc.stop(signal.SIGKILL)
    sender.join(timeout=10)
    assert errors, "the client should have lost its connection"
    assert _check_only_complete_versions(db_url) == {"killed": [1]}

    # 3. After a restart the store serves v1 intact and numbers the next upload v2.
    proc = _start(db_url, port)
    try:
        r = httpx.get(f"{url}/manifolds/killed", timeout=30)
        assert r.status_code == 200 and r.json()["versions"] == [1]
        assert httpx.post(f"{url}/manifolds", json=big, timeout=60).json()["version"] == 2
    finally:
        proc.stop()
    assert _check_only_complete_versions(db_url) == {"killed": [1, 2]}
