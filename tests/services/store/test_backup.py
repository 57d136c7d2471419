"""``manifolds store backup/restore`` on SQLite and PostgreSQL (when reachable), through the
CLI, while the store serves: the restored store has the same versions, checksums and bytes."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from services.store.settings import StoreSettings
from tests.services.store.conftest import BACKENDS, postgres_schema
from tests.services.store.helpers import TOKEN, live_store, make_document, upload_body


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "store", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def empty_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database of the same backend as the test's source (its own PG schema)."""
    if request.node.callspec.params["backend_url"] == "sqlite":
        yield f"sqlite:///{tmp_path / 'restored.sqlite3'}"
        return
    request.getfixturevalue("postgres_schema_url")  # skips when PostgreSQL is not reachable
    with postgres_schema("mm_store_restore") as url:
        yield url


def _snapshot(client) -> dict:
    """Every version of every manifold as the API serves it (arrays and checksums)."""
    out = {}
    for item in client.get("/manifolds", params={"limit": 500}).json()["items"]:
        for v in item["versions"]:
            detail = client.get(f"/manifolds/{item['name']}", params={"version": v}).json()
            document = client.get(f"/manifolds/{item['name']}/document", params={"version": v})
            out[(item["name"], v)] = (detail, document.json())
    return out


@pytest.mark.parametrize("backend_url", BACKENDS, indirect=True)
def test_backup_then_restore_gives_the_same_store(backend_url: str, empty_url: str, tmp_path):
    archive = tmp_path / "store.backup"
    settings = StoreSettings(database_url=backend_url, token=TOKEN, bus=False)
    with live_store(settings) as live, live.client(TOKEN) as c:
        for name, seed in (("bk-a", 0), ("bk-a", 1), ("bk-a", 2), ("bk-b", 3)):
            r = c.post("/manifolds", json=upload_body(name, make_document(seed=seed)),
                       headers={"Idempotency-Key": f"key-{seed}"})  # fmt: skip
            assert r.status_code == 201, r.text
        assert c.delete("/manifolds/bk-a/versions/2").status_code == 200
        before = _snapshot(c)
        done = _cli("backup", str(archive), "--database-url", backend_url)  # store still serving
        assert done.returncode == 0, done.stderr
        assert "2 manifold(s), 3 version(s)" in done.stdout
    done = _cli("restore", str(archive), "--database-url", empty_url)
    assert done.returncode == 0, done.stderr
    assert "restored 2 manifold(s), 3 version(s)" in done.stdout
    restored = StoreSettings(database_url=empty_url, token=TOKEN, bus=False)
    with live_store(restored) as live, live.client(TOKEN) as c:
        after = _snapshot(c)
        assert after.keys() == before.keys() == {("bk-a", 1), ("bk-a", 3), ("bk-b", 1)}
        for key, (detail, document) in before.items():
            assert after[key][0] == detail  # versions, checksums, arrays, metrics, times
            assert after[key][1] == document
        # The counters and the idempotency keys came along.
        again = c.post("/manifolds", json=upload_body("bk-a", make_document(seed=2)),
                       headers={"Idempotency-Key": "key-2"})  # fmt: skip
        assert (again.status_code, again.json()["version"]) == (200, 3)
        fresh = c.post("/manifolds", json=upload_body("bk-a", make_document(seed=9)))
        assert fresh.json()["version"] == 4
    # A second restore into the now non-empty database is refused, naming the reason.
    done = _cli("restore", str(archive), "--database-url", empty_url)
    assert done.returncode == 1 and "already holds 2 manifold(s)" in done.stderr


def test_backup_refuses_corrupt_arrays_and_restore_damaged_files(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'src.sqlite3'}"
    settings = StoreSettings(database_url=url, token=TOKEN, bus=False)
    with live_store(settings) as live, live.client(TOKEN) as c:
        assert c.post("/manifolds", json=upload_body("bk", make_document())).status_code == 201
    done = _cli("restore", str(tmp_path / "missing.backup"), "--database-url", url)
    assert done.returncode == 1 and "no backup file" in done.stderr
    (tmp_path / "junk.backup").write_bytes(b"not a zip")
    done = _cli("restore", str(tmp_path / "junk.backup"), "--database-url", url)
    assert done.returncode == 1 and "is not a store backup" in done.stderr
    engine = create_engine(url)
    with engine.begin() as conn:
        conn.execute(text("update version_arrays set data = zeroblob(length(data)) "
                          "where role = 'latent'"))  # fmt: skip
    engine.dispose()
    done = _cli("backup", str(tmp_path / "b.backup"), "--database-url", url)
    assert done.returncode == 1 and "'latent' of manifold 'bk' version 1 fails" in done.stderr
    assert not (tmp_path / "b.backup").exists()
