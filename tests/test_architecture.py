"""The layers: ``services/*`` use ``shared/``, never the reverse, and no service imports
another. import-linter checks the contracts in pyproject.toml (``[tool.importlinter]``)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

from tests.utils import REPO


def test_import_linter_contracts_are_kept() -> None:
    lint = Path(sys.executable).parent / "lint-imports"
    result = subprocess.run(
        [str(lint), "--no-cache"], cwd=REPO, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2 kept, 0 broken" in result.stdout, result.stdout


def test_every_service_package_is_in_the_independence_contract() -> None:
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    (independent,) = [c for c in config["contracts"] if c["type"] == "independence"]
    packages = sorted(
        f"services.{p.name}" for p in (REPO / "services").iterdir() if (p / "__init__.py").exists()
    )
    assert sorted(independent["modules"]) == packages


def test_services_read_bus_payloads_only_through_shared_bus() -> None:
    """One decoding path (issue 17): a service's subscriber or queryable never copies a
    payload itself (``payload.to_bytes()``), it goes through ``shared.bus.decode_sample``,
    ``sample_bytes`` or ``query_payload``, which refuse an oversized one by its size first.
    Clients that read replies (the CLI, the demo) are not services."""
    offenders = []
    for path in sorted((REPO / "services").glob("*/__main__.py")) + [
        REPO / "shared" / "liveview" / "__init__.py"
    ]:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if "payload.to_bytes()" in line:
                offenders.append(f"{path.relative_to(REPO)}:{n}: {line.strip()}")
    assert not offenders, "\n".join(offenders)
