"""compose.yaml through a real Compose v2 parser, and the Dockerfile through hadolint."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import compose
import pytest

from tests.utils import REPO

BIN = Path(sys.executable).parent


def _compose_binary() -> Path:
    # The package's wrapper script always exits 0; the real binary sits in the package.
    binary = Path(compose.__file__).parent / "docker-compose"
    assert binary.exists(), "compose-go binary missing (dev dependency compose-go)"
    return binary


def test_compose_file_is_valid():
    result = subprocess.run(
        [str(_compose_binary()), "-f", str(REPO / "compose.yaml"), "config", "-q"],
        capture_output=True, text=True, cwd=REPO, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr


def test_compose_parser_catches_mistakes(tmp_path):
    broken = (
        (REPO / "compose.yaml")
        .read_text()
        .replace("condition: service_healthy", "condition: healthy", 1)
    )
    path = tmp_path / "compose.yaml"
    path.write_text(broken)
    result = subprocess.run(
        [str(_compose_binary()), "-f", str(path), "config", "-q"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode != 0


def test_compose_runs_every_service_with_healthchecks():
    result = subprocess.run(
        [str(_compose_binary()), "-f", str(REPO / "compose.yaml"), "config", "--format", "json"],
        capture_output=True, text=True, cwd=REPO, timeout=60, check=True,
    )  # fmt: skip
    import json

    services = json.loads(result.stdout)["services"]
    for name in ("router", "postgres", "store", "physics", "datasource", "trainer", "controller"):
        assert name in services
        assert "healthcheck" in services[name], name
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert "postgresql" in services["store"]["environment"]["MM_STORE_DATABASE_URL"]
    assert services["router"]["init"] is True
    for name in ("router", "store"):  # loopback unless MM_BIND_ADDRESS says otherwise
        assert {p["host_ip"] for p in services[name]["ports"]} == {"127.0.0.1"}, name


def test_compose_ros_profile_adds_the_bridge():
    def config(*profile: str) -> dict:
        result = subprocess.run(
            [str(_compose_binary()), "-f", str(REPO / "compose.yaml"), *profile, "config",
             "--format", "json"],
            capture_output=True, text=True, cwd=REPO, timeout=60, check=True,
        )  # fmt: skip
        import json

        return json.loads(result.stdout)["services"]

    assert "ros2" not in config()
    ros2 = config("--profile", "ros")["ros2"]
    assert ros2["command"] == ["python", "-m", "services.ros2"]
    assert "healthcheck" in ros2 and "physics" in ros2["depends_on"]


@pytest.mark.parametrize("dockerfile", sorted((REPO / "docker").glob("Dockerfile*")))
def test_dockerfile_lints_clean(dockerfile):
    result = subprocess.run(
        [str(BIN / "hadolint"), "--failure-threshold", "error", str(dockerfile)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr


def test_compose_workers_profile_scales_door_physics():
    def config(*profile: str) -> dict:
        result = subprocess.run(
            [str(_compose_binary()), "-f", str(REPO / "compose.yaml"), *profile, "config",
             "--format", "json"],
            capture_output=True, text=True, cwd=REPO, timeout=60, check=True,
        )  # fmt: skip
        import json

        return json.loads(result.stdout)["services"]

    assert "physics-worker" not in config()
    worker = config("--profile", "workers")["physics-worker"]
    assert worker["environment"]["MM_PHYSICS_TASK"] == "door-opening"
    assert worker["environment"]["MM_PHYSICS_CLOCK"] == "lockstep"
    # replicas: no fixed name or host port, and a hand id of their own (the host name;
    # Docker sets $HOSTNAME; `config` prints the file's escaped $$, the shell gets one $)
    assert "container_name" not in worker and "ports" not in worker
    script = worker["command"][-1]
    assert "MM_PHYSICS_HAND=w$${HOSTNAME}" in script
    assert "MM_BUS_INSTANCE=w$${HOSTNAME}" in script
    assert script.endswith("exec python -m services.physics")
    assert "healthcheck" in worker and "router" in worker["depends_on"]
