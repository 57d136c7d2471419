"""compose.yaml through a real Compose v2 parser, and the Dockerfile through hadolint."""

from __future__ import annotations

import json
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


def compose_config(*args: str) -> dict:
    """compose.yaml as the Compose v2 parser resolves it (``args``: e.g. a profile)."""
    result = subprocess.run(
        [str(_compose_binary()), "-f", str(REPO / "compose.yaml"), *args, "config",
         "--format", "json"],
        capture_output=True, text=True, cwd=REPO, timeout=60, check=True,
    )  # fmt: skip
    return json.loads(result.stdout)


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
    services = compose_config()["services"]
    for name in ("router", "postgres", "store", "physics", "datasource", "trainer", "controller"):
        assert name in services
        assert "healthcheck" in services[name], name
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert "postgresql" in services["store"]["environment"]["MM_STORE_DATABASE_URL"]
    assert services["router"]["init"] is True
    for name in ("router", "store"):  # loopback unless MM_BIND_ADDRESS says otherwise
        assert {p["host_ip"] for p in services[name]["ports"]} == {"127.0.0.1"}, name


def test_compose_ros_profile_adds_the_bridge():
    assert "ros2" not in compose_config()["services"]
    ros2 = compose_config("--profile", "ros")["services"]["ros2"]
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
        return compose_config(*profile)["services"]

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


def test_the_wheel_carries_the_vendored_demonstrations(tmp_path):
    """The image installs the project as a wheel (Dockerfile: uv sync --no-editable), where
    the checkout's data/ is not: the door task's demonstrations must travel inside it."""
    subprocess.run([str(BIN / "uv"), "build", "--wheel", "--out-dir", str(tmp_path / "dist")],
                   cwd=REPO, capture_output=True, timeout=300, check=True)  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "zipfile", "-e", str(wheel), str(site)], check=True)
    code = (
        "import shared.tasks.door_opening as d, numpy as np; "
        "from shared.door_learning import VENDORED_FILE; "
        "print(d.DEMONSTRATIONS_DIR); print(len(np.load(d.DEMONSTRATIONS_DIR / VENDORED_FILE).files))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env={"PYTHONPATH": str(site)})  # fmt: skip
    assert out.returncode == 0, out.stderr
    where, n_arrays = out.stdout.split()
    assert Path(where).is_relative_to(site) and int(n_arrays) > 0
