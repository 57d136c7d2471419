"""Idempotent uploads: a retried or timed-out upload never creates two versions (issue 17)."""

from __future__ import annotations

import threading
import uuid

import pytest
from sqlalchemy import create_engine, text

from services.store.settings import StoreSettings
from shared.store_client import StoreClient, StoreUnavailable
from tests.services.store.helpers import TOKEN, LiveStore, live_store, make_document, upload_body


def _versions(url: str, name: str) -> list[int]:
    engine = create_engine(url)
    with engine.connect() as conn:
        rows = conn.execute(
            text(
                "select v.version from manifold_versions v join manifolds m "
                "on m.id = v.manifold_id where m.name = :n order by v.version"
            ),
            {"n": name},
        ).scalars()
        found = list(rows)
    engine.dispose()
    return found


def test_same_key_same_body_gives_the_stored_version(store: LiveStore) -> None:
    body = upload_body("idem", make_document())
    key = {"Idempotency-Key": str(uuid.uuid4())}
    with store.client(TOKEN) as c:
        first = c.post("/manifolds", json=body, headers=key)
        again = c.post("/manifolds", json=body, headers=key)
        other = c.post("/manifolds", json=body, headers={"Idempotency-Key": "another-key"})
        plain = c.post("/manifolds", json=body)
    assert first.status_code == 201 and "Idempotent-Replayed" not in first.headers
    assert again.status_code == 200 and again.headers["Idempotent-Replayed"] == "true"
    assert again.json() == first.json()
    assert (other.json()["version"], plain.json()["version"]) == (2, 3)
    assert _versions(store.settings.database_url, "idem") == [1, 2, 3]


def test_same_key_other_body_is_a_conflict(store: LiveStore) -> None:
    key = {"Idempotency-Key": "k-conflict"}
    with store.client(TOKEN) as c:
        assert c.post("/manifolds", json=upload_body("idem-c", make_document()), headers=key)
        r = c.post("/manifolds", json=upload_body("idem-c", make_document(seed=3)), headers=key)
        bad = c.post(
            "/manifolds",
            json=upload_body("idem-c", make_document()),
            headers={"Idempotency-Key": "../x"},
        )
    assert r.status_code == 409 and "different request body" in r.json()["detail"]
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == [
        "header",
        "Idempotency-Key",
    ]
    assert _versions(store.settings.database_url, "idem-c") == [1]


def test_one_key_is_per_name(store: LiveStore) -> None:
    key = {"Idempotency-Key": "shared-key"}
    with store.client(TOKEN) as c:
        a = c.post("/manifolds", json=upload_body("idem-a", make_document()), headers=key)
        b = c.post("/manifolds", json=upload_body("idem-b", make_document()), headers=key)
    assert (a.status_code, b.status_code) == (201, 201)


def test_parallel_retries_of_one_upload_store_one_version(store: LiveStore) -> None:
    body = upload_body("idem-par", make_document())
    key = {"Idempotency-Key": str(uuid.uuid4())}
    answers: list[tuple[int, int]] = []

    def post() -> None:
        with store.client(TOKEN) as c:
            r = c.post("/manifolds", json=body, headers=key)
            answers.append((r.status_code, r.json()["version"]))

    threads = [threading.Thread(target=post) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert sorted(s for s, _ in answers) == [200] * 7 + [201]
    assert {v for _, v in answers} == {1}
    assert _versions(store.settings.database_url, "idem-par") == [1]


@pytest.mark.slow
def test_client_retries_after_a_timeout_and_learns_the_committed_version(tmp_path) -> None:
    """The store holds the upload open 2 s before committing; the client gives up after 0.4 s.

    Before issue 17 the client reported a failure for a version that the store committed.
    """
    url = f"sqlite:///{tmp_path / 'store.sqlite3'}"
    settings = StoreSettings(database_url=url, token=TOKEN, bus=False, test_commit_delay_s=2.0)
    with live_store(settings) as live, StoreClient(url=live.url, token=TOKEN) as client:
        with pytest.raises(StoreUnavailable, match="Idempotency-Key .*1 attempt"):
            client.upload("slow", make_document(), attempts=1, timeout_s=0.4, idempotency_key="k1")
        created = client.upload(
            "slow", make_document(), attempts=10, timeout_s=0.4, idempotency_key="k1"
        )
        assert created["version"] == 1 and created["replayed"] is True
        assert _versions(url, "slow") == [1]
