"""The bus's access-control policy as data (shared/bus_access.py): built from shared/keys.py,
checked-in docker/router.json5 up to date, credentials and their settings."""

from __future__ import annotations

import json
import re
import stat

import pytest
import zenoh

from services.cli.up import OPTIONAL_SERVICES, SERVICES
from shared import bus_access, keys
from shared.bus import client_config
from shared.settings import BusSettings, SettingsError, load
from tests.utils import REPO


def _grants(user):
    return bus_access.grants()[user] + bus_access.everyone()


def may(user: str, message: str, key: str) -> bool:
    """Whether ``user`` may send ``message`` on ``key`` (the rules' allow-only semantics)."""
    return any(
        message in g.messages
        and any(zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(k)) for k in g.key_exprs)
        for g in _grants(user)
    )


def test_docker_router_config_is_generated_from_keys():
    text = (REPO / "docker" / "router.json5").read_text()
    assert text == bus_access.compose_router_config(), (
        "docker/router.json5 is stale: manifolds secure router-config -o docker/router.json5"
    )
    body = json.loads(re.sub(r"^//.*\n", "", text, flags=re.M))
    assert body["access_control"]["default_permission"] == "deny"
    assert body["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/secrets/bus_users"
    zenoh.Config.from_file(str(REPO / "docker" / "router.json5"))  # zenoh accepts it


def test_every_physics_operation_is_classified():
    classified = (
        bus_access.PHYSICS_DRIVE_OPS
        + bus_access.PHYSICS_READ_OPS
        + bus_access.PHYSICS_PUBLISHED_OPS
    )
    assert sorted(classified) == sorted(keys.PHYSICS_OPS)


def test_the_rules_of_issue_17():
    target, state = keys.hand_target("rh"), keys.hand_state("lh")
    users = bus_access.USERS
    assert {u for u in users if may(u, "put", target)} == {"controller", "ros2"}
    assert {u for u in users if may(u, "put", state)} == {"physics"}
    for op in ("reset", "step"):
        askers = {u for u in users if may(u, "query", keys.physics("rh", op))}
        assert askers == {"datasource", "controller", "evaluation"}, op
    for u in users:  # anyone reads
        assert may(u, "declare_subscriber", target) and may(u, "liveliness_query", keys.ALIVE_ALL)
        assert may(u, "query", keys.physics_info())
    # a service serves only its own queryables and declares only its own liveliness
    assert {u for u in users if may(u, "declare_queryable", keys.physics_reset())} == {"physics"}
    assert {u for u in users if may(u, "reply", keys.TRAINER_TRAIN)} == {"trainer"}
    assert {u for u in users if may(u, "liveliness_token", keys.alive("physics", "x"))} == {
        "physics"
    }
    assert {u for u in users if may(u, "put", keys.store_manifold("m"))} == {"store"}
    # the ROS 2 node talks ROS 2 only (and reads like everyone)
    ros_topic = keys.ros2_topic(
        0, "/rh/joint_states", "sensor_msgs/msg/JointState", "TypeHashNotSupported"
    )
    assert may("ros2-node", "put", ros_topic) and may("ros2", "declare_subscriber", ros_topic)
    assert not may("ros2-node", "put", keys.ROOT_ALL)
    assert not may("ros2-node", "query", keys.DATASOURCE_RECORD)


def test_every_launched_service_has_a_user():
    assert set(SERVICES + OPTIONAL_SERVICES) <= set(bus_access.USERS)
    assert set(bus_access.SERVICE_USERS) <= set(bus_access.USERS)


def test_compose_services_log_in_as_themselves():
    from tests.test_deploy import compose_config

    config = compose_config("--profile", "ros", "--profile", "workers")
    for name, service in config["services"].items():
        if name in ("router", "postgres"):
            continue
        user = {"physics-worker": "physics"}.get(name, name)
        assert service["environment"]["MM_BUS_USERNAME"] == user
        assert service["environment"]["MM_BUS_PASSWORD_FILE"] == "/run/secrets/bus_password"
        bus_secrets = [s for s in service["secrets"] if s["source"].startswith("bus_")]
        assert bus_secrets == [{"source": f"bus_password_{user}", "target": "bus_password"}]
        # besides: the store's write token, for the store and the one service that uploads
        others = [s["source"] for s in service["secrets"] if s not in bus_secrets]
        assert others == (["store_token"] if name in ("store", "trainer") else [])
    router = config["services"]["router"]
    assert "/etc/zenoh/router.json5" in router["command"]
    # the REST plugin bypasses access control: loopback of the router's container only
    assert router["command"][router["command"].index("--rest-http-port") + 1].startswith(
        "127.0.0.1:"
    )
    assert any(
        v["source"].endswith("docker/router.json5") and v["read_only"] for v in router["volumes"]
    )


def test_credentials_files(tmp_path):
    files = bus_access.write_credentials(tmp_path)
    assert set(files) == set(bus_access.USERS)
    lines = (tmp_path / bus_access.DICTIONARY_NAME).read_text().splitlines()
    assert lines == [f"{u}:{files[u].read_text()}" for u in bus_access.USERS]
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files.values())
    before = files["physics"].read_text()
    assert bus_access.write_credentials(tmp_path)["physics"].read_text() == before  # kept


def test_bus_settings_credentials(tmp_path, monkeypatch):
    secret = tmp_path / "pw"
    secret.write_text("s3cret\n")
    monkeypatch.setenv("MM_BUS_USERNAME", "physics")
    monkeypatch.setenv("MM_BUS_PASSWORD_FILE", str(secret))
    settings = load(BusSettings)
    assert settings.password.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(settings)
    usrpwd = json.loads(client_config(settings).get_json("transport/auth/usrpwd"))
    assert (usrpwd["user"], usrpwd["password"]) == ("physics", "s3cret")
    monkeypatch.setenv("MM_BUS_PASSWORD", "other")
    with pytest.raises(SettingsError, match="MM_BUS_PASSWORD or MM_BUS_PASSWORD_FILE"):
        load(BusSettings)
    monkeypatch.delenv("MM_BUS_PASSWORD")
    monkeypatch.delenv("MM_BUS_PASSWORD_FILE")
    with pytest.raises(SettingsError, match="MM_BUS_USERNAME and MM_BUS_PASSWORD"):
        load(BusSettings)


def test_operations_doc_lists_every_user():
    text = (REPO / "docs" / "operations.md").read_text()
    section = text[text.index("## Running it securely") :]
    table = [line for line in section.splitlines() if line.startswith("| `")]
    listed = {name for line in table for name in re.findall(r"`([a-z0-9-]+)`", line.split("|")[1])}
    assert listed == set(bus_access.USERS)
