"""``schemathesis run --checks all`` against the live OpenAPI schema (bounded examples and time).

The server has no token (so the schema declares no auth) and holds one manifold
named like the schema's example name, so generated requests reach real data.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from services.store.settings import StoreSettings
from tests.services.store.helpers import live_store, make_document, upload_body

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"
CONFIG = Path(__file__).with_name("schemathesis.toml")


@pytest.mark.slow
def test_schemathesis_all_checks_pass(tmp_path) -> None:
    settings = StoreSettings(database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", bus=False)
    with live_store(settings) as store, store.client() as c:
        assert (
            c.post("/manifolds", json=upload_body("cap-turning", make_document())).status_code
            == 201
        )
        # The first grid.png renders ~100 MuJoCo frames (seconds on a loaded 2-core
        # machine); later requests hit the per-version cache. Warm it, and bound the
        # response time generously: this suite checks behaviour, `make bench` speed.
        assert c.get("/manifolds/cap-turning/figures/grid.png", timeout=120).status_code == 200
        cmd = [
            str(SCHEMATHESIS),
            "--config-file",
            str(CONFIG),
            "run",
            f"{store.url}/openapi.json",
            "--checks",
            "all",
            "--max-examples",
            "8",
            "--seed",
            "1",
            "--request-timeout",
            "60",
            "--max-response-time",
            "60",
            "--no-color",
        ]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=150, cwd=tmp_path)
        except subprocess.TimeoutExpired as exc:
            pytest.fail(f"schemathesis did not finish in 150 s:\n{(exc.stdout or '')[-3000:]}")
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
