"""``schemathesis run --checks all`` against the live OpenAPI schema, two seeds (issue 17).

The server has no token (so the schema declares no auth and the writes are fuzzed too) and
holds one manifold of four versions, named as ``schemathesis.toml`` binds it, so
that generated requests reach real data and the stateful phase follows the OpenAPI links
from ``GET /manifolds`` to every operation on a version. Only positive_data_acceptance is
relaxed, and only for the rules JSON Schema cannot state (see the toml). The coverage phase
is deterministic, so the second seed runs the seeded phases only.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from services.store.settings import StoreSettings
from tests.services.store.helpers import live_store, make_document, upload_body

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"
CONFIG = Path(__file__).with_name("schemathesis.toml")
RUNS = ((1, "examples,coverage,fuzzing,stateful"), (2, "examples,fuzzing,stateful"))
#: Operations on one version that the links from GET /manifolds lead to (app.VERSION_OPERATIONS).
LINKED_OPERATIONS = 7


@pytest.mark.slow
@pytest.mark.timeout(900)  # a loaded 2-core machine: the grid render alone can take minutes
def test_schemathesis_all_checks_pass_with_two_seeds(tmp_path) -> None:
    settings = StoreSettings(database_url=f"sqlite:///{tmp_path / 's.sqlite3'}", bus=False)
    outputs = []
    with live_store(settings) as store, store.client() as c:
        for seed in range(4):
            r = c.post("/manifolds", json=upload_body("cap-kept", make_document(seed=seed)))
            assert r.status_code == 201, r.text
        # The first grid.png renders ~100 MuJoCo frames (seconds on an idle 2-core machine,
        # minutes on a loaded one); later requests hit the per-version cache. Warm it, with
        # a generous bound: this suite checks behaviour, `make bench` speed.
        r = c.get("/manifolds/cap-kept/figures/grid.png", timeout=300)
        assert r.status_code == 200
        for seed, phases in RUNS:
            cmd = [
                str(SCHEMATHESIS),
                "--config-file",
                str(CONFIG),
                "run",
                f"{store.url}/openapi.json",
                "--checks",
                "all",
                "--phases",
                phases,
                "--max-examples",
                "5",
                "--seed",
                str(seed),
                "--request-timeout",
                "120",
                "--max-response-time",
                "120",
                "--no-color",
            ]
            try:
                done = subprocess.run(
                    cmd, capture_output=True, text=True, timeout=400, cwd=tmp_path
                )
            except subprocess.TimeoutExpired as exc:
                pytest.fail(f"schemathesis did not finish in 400 s:\n{(exc.stdout or '')[-3000:]}")
            assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
            assert "ST202" not in done.stdout
            outputs.append(done.stdout)
    for out in outputs:
        covered = re.search(r"API Links:\s+(\d+) covered", out)
        assert covered and int(covered.group(1)) >= LINKED_OPERATIONS, out[-3000:]
