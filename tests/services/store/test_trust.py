"""The store trusts nothing it did not just check: corrupt blobs behind a hot model cache,
a deleted or replaced SQLite file, a database that stops answering (issue 17)."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import create_engine, text

from services.store.settings import StoreSettings
from tests.services.store.helpers import TOKEN, LiveStore, live_store, make_model, upload_body

READS = (
    ("GET", "/manifolds/{n}", {}, None),
    ("GET", "/manifolds/{n}", {"Accept": "application/octet-stream"}, None),
    ("GET", "/manifolds/{n}/document", {}, None),
    ("POST", "/manifolds/{n}/evaluate", {}, {"latent": [[0.1, 2.0]]}),
    ("POST", "/manifolds/{n}/project", {}, None),
    ("GET", "/manifolds/{n}/trajectory?radius=2.0&steps=5", {}, None),
    ("GET", "/manifolds/{n}/figures/latent.png", {}, None),
)


def _read_all(client, name: str, model) -> list[int]:
    statuses = []
    for method, path, headers, body in READS:
        if path.endswith("/project"):
            body = {"postures": np.asarray(model.Y_[:2]).tolist()}
        r = client.request(method, path.format(n=name), headers=headers, json=body)
        statuses.append(r.status_code)
    return statuses


def _zero_posture_bytes(url: str, name: str) -> None:
    """Zero 8 bytes inside the stored posture blob, through SQL (the server's cache is warm)."""
    engine = create_engine(url)
    with engine.begin() as conn:
        vid = conn.execute(
            text(
                "select v.id from manifold_versions v join manifolds m on m.id = v.manifold_id "
                "where m.name = :n"
            ),
            {"n": name},
        ).scalar_one()
        data = bytearray(
            conn.execute(
                text("select data from version_arrays where version_id = :i and role='postures'"),
                {"i": vid},
            ).scalar_one()
        )
        data[80:88] = bytes(8)
        conn.execute(
            text("update version_arrays set data = :d where version_id = :i and role='postures'"),
            {"d": bytes(data), "i": vid},
        )
    engine.dispose()


def test_corrupt_blob_is_refused_by_every_read_even_when_cached(
    store: LiveStore, caplog: pytest.LogCaptureFixture
) -> None:
    model = make_model()
    with store.client(TOKEN) as c:
        assert (
            c.post("/manifolds", json=upload_body("trust-me", model.to_dict())).status_code == 201
        )
        # Every read once, so the model and the figure are cached.
        assert _read_all(c, "trust-me", model) == [200] * len(READS)
        _zero_posture_bytes(store.settings.database_url, "trust-me")
        with caplog.at_level(logging.ERROR, logger="mm.store"):
            statuses = _read_all(c, "trust-me", model)
            body = c.get("/manifolds/trust-me").json()
        assert statuses == [500] * len(READS)
    assert body["error"] == "corrupted_data"
    assert (body["name"], body["version"], body["array"]) == ("trust-me", 1, "postures")
    assert "fails its SHA-256 checksum" in body["detail"]
    corrupt_lines = [r for r in caplog.records if r.getMessage().startswith("corrupt: ")]
    assert len(corrupt_lines) == len(READS) + 1, [r.getMessage() for r in caplog.records]


def test_corrupt_file_bytes_give_the_documented_500(tmp_path: Path) -> None:
    """8 zeroed bytes in the SQLite file itself (store restarted: nothing cached)."""
    db = tmp_path / "store.sqlite3"
    settings = StoreSettings(database_url=f"sqlite:///{db}", token=TOKEN, bus=False)
    model = make_model()
    with live_store(settings) as live, live.client(TOKEN) as c:
        assert c.post("/manifolds", json=upload_body("cap", model.to_dict())).status_code == 201
    raw = bytearray(db.read_bytes())  # the WAL is checkpointed when the last connection closes
    at = raw.find(np.ascontiguousarray(model.Y_, dtype="<f8").tobytes()[:64])
    assert at > 0, "the posture blob is not in the main file"
    raw[at + 16 : at + 24] = bytes(8)
    db.write_bytes(bytes(raw))
    with live_store(settings) as live, live.client() as c:
        statuses = _read_all(c, "cap", model)
        body = c.get("/manifolds/cap").json()
    assert statuses == [500] * len(READS)
    assert body["error"] == "corrupted_data" and body["array"] == "postures"


def _sqlite_store(tmp_path: Path):
    db = tmp_path / "store.sqlite3"
    return db, StoreSettings(database_url=f"sqlite:///{db}", token=TOKEN, bus=False)


def test_healthz_and_writes_notice_a_deleted_sqlite_file(tmp_path: Path) -> None:
    db, settings = _sqlite_store(tmp_path)
    body = upload_body("cap", make_model().to_dict())
    with live_store(settings) as live, live.client(TOKEN) as c:
        assert c.post("/manifolds", json=body).status_code == 201
        assert c.get("/healthz").status_code == 200
        for suffix in ("", "-wal", "-shm"):
            Path(f"{db}{suffix}").unlink(missing_ok=True)
        r = c.get("/healthz")
        assert r.status_code == 503 and "is gone" in r.json()["detail"], r.text
        r = c.post("/manifolds", json=body)
        assert r.status_code == 503 and "is gone" in r.json()["detail"], r.text
        assert c.delete("/manifolds/cap/versions/1").status_code == 503


def test_healthz_notices_a_replaced_sqlite_file(tmp_path: Path) -> None:
    db, settings = _sqlite_store(tmp_path)
    with live_store(settings) as live, live.client(TOKEN) as c:
        assert c.get("/healthz").status_code == 200
        shutil.copy(db, tmp_path / "other.sqlite3")
        os.replace(tmp_path / "other.sqlite3", db)  # same name, another inode
        r = c.get("/healthz")
        assert r.status_code == 503 and "replaced" in r.json()["detail"], r.text


def test_healthz_fails_when_the_database_stops_answering(backend_url: str, tmp_path: Path) -> None:
    """A query, not only the file: with the tables gone /healthz says 503 (both backends)."""
    settings = StoreSettings(database_url=backend_url, token=TOKEN, bus=False)
    with live_store(settings) as live, live.client(TOKEN) as c:
        assert c.get("/healthz").status_code == 200
        engine = create_engine(backend_url)
        with engine.begin() as conn:
            for table in ("version_arrays", "manifold_versions", "manifolds", "alembic_version"):
                conn.execute(text(f"drop table {table}"))
        engine.dispose()
        r = c.get("/healthz")
        assert r.status_code == 503, r.text
        r = c.get("/manifolds/cap")
        assert r.status_code == 500 and r.json()["error"] == "database_error", r.text


def test_writes_need_the_token_from_a_secret_file(tmp_path: Path) -> None:
    """compose passes the token as a secret file (MM_STORE_TOKEN_FILE); no blank default."""
    secret = tmp_path / "store_token"
    secret.write_text("file-token\n")
    settings = StoreSettings(
        database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", token_file=secret, bus=False
    )
    body = upload_body("cap", make_model().to_dict())
    with live_store(settings) as live:
        with live.client() as c:
            assert c.post("/manifolds", json=body).status_code == 401
            assert c.get("/healthz").status_code == 200  # reads stay open
        with live.client("file-token") as c:
            assert c.post("/manifolds", json=body).status_code == 201
    secret.write_text("  \n")
    with pytest.raises(ValueError, match="MM_STORE_TOKEN_FILE: .* is empty"):
        StoreSettings(token_file=secret)
