"""docs/messages.md is usable from zenoh-cli, a Zenoh client we did not write."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.utils import python_module

ZENOH = Path(sys.executable).parent / "zenoh"


def _z(router: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(ZENOH), "--mode", "client", "--connect", router, *args],
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip


def test_liveliness_and_json_put_from_zenoh_cli(router):
    with python_module("services.probe", "--instance", "cli") as probe:
        probe.wait_for_line("probe cli alive", timeout=30)
        result = _z(router, "liveliness", "get", "-k", "mm/alive/**", "-t", "2")
        assert result.returncode == 0, result.stderr
        keys_seen = [json.loads(line)["key"] for line in result.stdout.splitlines() if line.strip()]
        assert "mm/alive/probe/cli" in keys_seen
        # A malformed put is dropped with a logged reason; the probe keeps running.
        result = _z(router, "put", "-k", "mm/probe/cli/in", "-v", '{"q": [1]}')
        assert result.returncode == 0, result.stderr
        probe.wait_for_line("dropped message on mm/probe/cli/in", timeout=10)
        assert probe.alive()
