"""A secured bus, for real: the project's router with MM_ROUTER_CONFIG (user/password
authentication, default-deny access control from shared/bus_access.py, a TLS endpoint with a
certificate made here), real sessions, and store + physics + controller each logged in as
itself."""

from __future__ import annotations

import json
import subprocess
import time

import numpy as np
import pytest

from shared import bus_access, keys
from shared.bus import BusError, open_session, query
from shared.controller_client import turn
from shared.messages import PhysicsInfo, ResetRequest, encode_joints
from shared.messages.controller import TurnRequest
from shared.settings import BusSettings
from shared.store_client import StoreClient
from tests.utils import free_port, python_module, service_env


def _openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certificates(directory) -> dict[str, str]:
    """A throw-away CA and a router certificate it signed, for 127.0.0.1 / localhost."""
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=mm-test-ca", cwd=directory)  # fmt: skip
    _openssl("req", *ec, "-keyout", "router.key", "-out", "router.csr", "-subj", "/CN=localhost",
             cwd=directory)  # fmt: skip
    (directory / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "router.pem", "-days", "2", "-extfile", "ext.cnf",
             cwd=directory)  # fmt: skip
    return {name: str(directory / f"{name}.pem") for name in ("ca", "router")} | {
        "key": str(directory / "router.key")
    }


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """A secured router on a tcp/ and a tls/ endpoint."""
    directory = tmp_path_factory.mktemp("secured-bus")
    files = bus_access.write_credentials(directory / "secrets")
    certs = make_certificates(directory)
    config = bus_access.router_security(str(directory / "secrets" / bus_access.DICTIONARY_NAME))
    config["transport"]["link"] = {
        "tls": {"listen_certificate": certs["router"], "listen_private_key": certs["key"]}
    }
    (directory / "router.json5").write_text(json.dumps(config))
    tcp, tls = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    env = service_env(tcp, MM_ROUTER_LISTEN=f"{tcp},{tls}",
                      MM_ROUTER_CONFIG=str(directory / "router.json5"))  # fmt: skip
    with python_module("services.cli.router", env=env) as router:
        router.wait_for_line("router ready", timeout=20)
        yield {"tcp": tcp, "tls": tls, "files": files, "ca": certs["ca"], "router": router}
    assert "open bus" not in router.output


def _settings(secured, user: str | None, **extra) -> BusSettings:
    credentials = {"username": user, "password_file": secured["files"][user]} if user else {}
    return BusSettings(**{"connect": [secured["tcp"]], **credentials, **extra})


def session(secured, user: str | None, **extra):
    return open_session(_settings(secured, user, **extra))


def test_without_credentials_no_connection(secured):
    with pytest.raises(BusError, match="needs MM_BUS_USERNAME"):
        session(secured, None, connect_timeout_ms=500)
    wrong = BusSettings(connect=[secured["tcp"]], username="controller",
                        password="not-the-password", connect_timeout_ms=500)  # fmt: skip
    with pytest.raises(BusError, match="wrong MM_BUS_USERNAME"):
        open_session(wrong)
    # the right password of another user is the wrong one for this user
    stolen = BusSettings(connect=[secured["tcp"]], username="controller",
                         password_file=secured["files"]["operator"], connect_timeout_ms=500)  # fmt: skip
    with pytest.raises(BusError):
        open_session(stolen)


def test_tls_endpoint_with_a_self_made_certificate(secured):
    over_tls = {"connect": [secured["tls"]], "tls_root_ca": secured["ca"]}
    with session(secured, "operator", **over_tls) as s, session(secured, "probe") as probe:
        got = []
        sub = s.declare_subscriber(keys.probe_out("t"), lambda sample: got.append(sample))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:  # until the subscription has arrived
            probe.put(keys.probe_out("t"), b"over tls")
            time.sleep(0.05)
        sub.undeclare()
        assert got and got[0].payload.to_bytes() == b"over tls"
    # a client that does not trust the CA does not connect
    with pytest.raises(BusError):
        session(secured, "operator", connect=[secured["tls"]], connect_timeout_ms=500)


# --- the system, each service logged in as itself ------------------------------------------
@pytest.fixture(scope="module")
def system(secured, structured_manifold, tmp_path_factory):
    data = tmp_path_factory.mktemp("secured-system")
    port = free_port()
    env = service_env(
        secured["tcp"],
        MM_STORE_PORT=str(port),
        MM_STORE_URL=f"http://127.0.0.1:{port}",
        MM_STORE_DATABASE_URL=f"sqlite:///{data / 'store.sqlite3'}",
        MM_PHYSICS_SPEED="2",
        MM_CONTROLLER_TELEMETRY_DIR=str(data / "telemetry"),
    )
    procs = {
        name: python_module(
            f"services.{name}",
            env=dict(env, MM_BUS_USERNAME=name, MM_BUS_PASSWORD_FILE=str(secured["files"][name])),
        )  # fmt: skip
        for name in ("store", "physics", "controller")
    }
    try:
        for proc in procs.values():
            proc.start()
        procs["store"].wait_for_line("store ready", timeout=60)
        with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:
            client.upload("cap-turning-structured", structured_manifold.to_dict(),
                          method="structured")  # fmt: skip
        procs["physics"].wait_for_line("physics ready", timeout=60)
        procs["controller"].wait_for_line("ready", timeout=60)
        yield procs
    finally:
        for proc in procs.values():
            proc.stop()


def _target(s) -> np.ndarray:
    return np.array(PhysicsInfo.decode(query(s, keys.physics_info())).target)


def test_a_user_without_the_right_cannot_drive_the_hand(secured, system):
    with session(secured, "operator") as op, session(secured, "controller") as ctl:
        ranges = np.array(PhysicsInfo.decode(query(op, keys.physics_info())).joint_ranges)
        before = _target(op)
        wanted = ranges.mean(axis=1) + 0.1 * (ranges[:, 1] - ranges[:, 0])
        mark = system["physics"].mark()
        for _ in range(20):
            op.put(keys.hand_target(), encode_joints(wanted))
        with pytest.raises(
            BusError, match="without a reply"
        ):  # dropped by the router, not answered
            query(op, keys.physics_reset(), ResetRequest(cap_radius_cm=3.0).encode(), timeout_s=2)
        np.testing.assert_array_equal(_target(op), before)
        # the same target from the controller arrives: the rule, not the wiring, stopped it
        deadline = time.monotonic() + 10
        while np.array_equal(_target(op), before) and time.monotonic() < deadline:
            ctl.put(keys.hand_target(), encode_joints(wanted))
            time.sleep(0.05)
        assert not np.array_equal(_target(op), before)
    assert "reset" not in "\n".join(system["physics"].lines[mark:]).lower()
    assert system["physics"].alive()


def test_a_turn_through_the_secure_config(secured, system):
    with session(secured, "evaluation") as s:
        reply = turn(s, TurnRequest(method="structured", cycles=1), radius_cm=2.5)
    # The whole path ran under the rules: the manifold from the store, states to the
    # controller, its targets to physics (the grasp closed on the cap: the radius read from
    # it), and the cap turned forward (a target dropped by the rules would leave it still).
    assert reply.manifold == "cap-turning-structured" and reply.version == 1
    assert abs(reply.estimated_radius_cm - 2.5) < 0.3
    assert len(reply.degrees_per_cycle) == 1 and reply.sim_time_s > 0
    assert reply.degrees_per_cycle[0] > 0, reply.degrees_per_cycle
    assert reply.net_rotation_deg > 0, reply.net_rotation_deg


# --- the launcher and the router on their own -----------------------------------------------
def test_up_secure_generates_credentials_and_runs_secured(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = service_env(endpoint, MM_ROUTER_LISTEN=endpoint)
    up = python_module("services.cli", "up", "--secure", "--secure-dir", str(tmp_path),
                       "--services", "", "--probes", "1", "--exit-when-up", env=env)  # fmt: skip
    with up:
        up.proc.wait(timeout=90)
    assert up.proc.returncode == 0, up.output
    assert "all up: probe-1" in up.output and "secured bus" in up.output
    assert "open bus" not in up.output
    assert (tmp_path / "router.json5").exists() and (tmp_path / "bus_users.txt").exists()


def test_open_router_warns_once_and_stays_on_loopback():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with python_module("services.cli.router", env=service_env(endpoint,
                       MM_ROUTER_LISTEN=endpoint)) as router:  # fmt: skip
        router.wait_for_line("router ready", timeout=20)
        assert sum("open bus" in line for line in router.lines) == 1
    exposed = f"tcp/0.0.0.0:{free_port()}"
    with python_module("services.cli.router", env=service_env(endpoint,
                       MM_ROUTER_LISTEN=exposed)) as router:  # fmt: skip
        assert router.proc.wait(timeout=20) == 2
    assert "refusing to listen on tcp/0.0.0.0" in router.output
