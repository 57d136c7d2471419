"""The trainer's upload (``jobs.store_upload``) after a client-side timeout (issue 17).

The store holds each upload transaction open 2 s (MM_STORE_TEST_COMMIT_DELAY_S) and the
trainer's client gives up on an attempt after 0.4 s: it retries with the same
Idempotency-Key and reports the version that the store committed, which is the only one.
"""

from __future__ import annotations

import pytest

from services.store.settings import StoreSettings
from services.trainer.jobs import store_upload
from shared.store_client import StoreClient
from tests.services.store.helpers import TOKEN, live_store, make_model


@pytest.mark.slow
def test_trainer_learns_the_version_committed_after_its_timeout(tmp_path, monkeypatch) -> None:
    url = f"sqlite:///{tmp_path / 'store.sqlite3'}"
    settings = StoreSettings(database_url=url, token=TOKEN, bus=False, test_commit_delay_s=2.0)
    with live_store(settings) as live:
        monkeypatch.setenv("MM_STORE_URL", live.url)
        monkeypatch.setenv("MM_STORE_TOKEN", TOKEN)
        monkeypatch.setenv("MM_STORE_UPLOAD_TIMEOUT_S", "0.4")
        monkeypatch.setenv("MM_STORE_UPLOAD_ATTEMPTS", "10")
        version = store_upload(
            "cap", make_model(), task="cap-turning", method="paper", metrics={"e": 0.1}
        )
        with StoreClient(url=live.url) as client:
            stored = client.get("cap", arrays=False)
    assert version == 1
    assert stored["versions"] == [1]
