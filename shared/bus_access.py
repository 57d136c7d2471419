"""Who may do what on the bus: Zenoh's user/password authentication and access control.

The router's security section (``transport/auth/usrpwd`` and ``access_control``) is
built here from :mod:`shared.keys`, so a key renamed there changes the rules too;
``docker/router.json5`` is this module's output (``manifolds secure router-config``;
a test checks that the file is up to date). No Zenoh import: the rules are data,
testable without a router.

The policy (docs/operations.md, "Running it securely"):

* every user is a service (``physics``, ``controller``...) or a person at the CLI
  (``operator``: ask the datasource to record, the trainer to train, the controller to
  turn; status, log, probes; ``evaluation``: the operator's rights plus resetting and
  stepping physics, for the commands that drive physics themselves: ``manifolds record``,
  ``turn --radius``, ``evaluate``, ``demo``); ``ros2-node`` is a ROS 2 node on rmw_zenoh
  talking to the bridge (on the ROS 2 domain the config was made for);
* anyone authenticated may read: subscribe, ask who is alive, query physics' ``info``
  and ``render``; the router delivers (egress) everything the rules let in;
* what a user may send (ingress) is listed per user below, default deny: only the
  controller and the ROS 2 bridge put hand targets, only physics publishes hand state
  and serves the physics queryables, only the datasource, the controller and evaluation
  reset or step physics, each service declares only its own liveliness token and serves
  only its own queryables. Uploads to the store go over HTTP with the store's write
  token (``MM_STORE_TOKEN``, which compose gives the trainer only); on the bus only the
  store announces stored manifolds.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared import keys

#: every message kind zenoh's access control knows
MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")

#: physics operations by who may ask for them (every op in keys.PHYSICS_OPS is in one)
PHYSICS_DRIVE_OPS = ("reset", "step", "lease")  # drive the hand: the lease-holding kinds only
PHYSICS_READ_OPS = ("info", "render")  # anyone authenticated
PHYSICS_PUBLISHED_OPS = ("events",)  # published by physics, not a queryable

#: the ROS 2 domain of the checked-in docker/router.json5 (compose's ROS_DOMAIN_ID default)
DEFAULT_ROS_DOMAIN = 0

DICTIONARY_NAME = "bus_users.txt"
COMPOSE_DICTIONARY = "/run/secrets/bus_users"


@dataclass(frozen=True)
class Grant:
    """Messages a user may send into the router (ingress) on some key expressions."""

    name: str
    messages: tuple[str, ...]
    key_exprs: tuple[str, ...]


def _physics_ops() -> None:
    classified = {*PHYSICS_DRIVE_OPS, *PHYSICS_READ_OPS, *PHYSICS_PUBLISHED_OPS}
    if classified != set(keys.PHYSICS_OPS):
        raise ValueError(
            f"shared/bus_access.py: classify the physics operations "
            f"{sorted(set(keys.PHYSICS_OPS) ^ classified)} (drive, read or published)"
        )


def _put(*key_exprs: str) -> Grant:
    return Grant("put", ("put",), key_exprs)


def _ask(name: str, *key_exprs: str) -> Grant:
    return Grant(name, ("query",), key_exprs)


def _serve(*key_exprs: str) -> Grant:
    return Grant("serve", ("declare_queryable", "reply"), key_exprs)


def _alive(service: str) -> Grant:
    return Grant("alive", ("liveliness_token",), (keys.alive_any(service),))


def _ros_space(domain: int) -> Grant:
    return Grant("ros2", MESSAGES, (keys.ros2_data_all(domain), keys.ros2_liveliness_all(domain)))


def grants(ros_domain: int = DEFAULT_ROS_DOMAIN) -> dict[str, tuple[Grant, ...]]:
    """username -> what it may send, on top of :func:`everyone`."""
    _physics_ops()
    drive = tuple(keys.physics_any(op) for op in PHYSICS_DRIVE_OPS)
    served = tuple(keys.physics_any(op) for op in (*PHYSICS_DRIVE_OPS, *PHYSICS_READ_OPS))
    operate = _ask("operate", keys.DATASOURCE_RECORD, keys.TRAINER_TRAIN, keys.CONTROLLER_TURN_ALL)
    wiring = Grant("probe", ("put",), (keys.PROBE_IN_ALL,))  # `manifolds up --probes` checks
    return {
        "physics": (
            _put(keys.HAND_STATE_ALL, *(keys.physics_any(op) for op in PHYSICS_PUBLISHED_OPS)),
            _serve(*served),
            _alive("physics"),
        ),
        "controller": (
            _put(keys.HAND_TARGET_ALL),
            _ask("drive", *drive),
            _serve(keys.CONTROLLER_TURN_ALL),
            _alive("controller"),
        ),
        "ros2": (
            _put(keys.HAND_TARGET_ALL),
            _ask("lease", keys.physics_any("lease")),  # its targets come under a lease
            _alive("ros2"),
            _ros_space(ros_domain),
        ),
        "datasource": (
            _put(keys.DEMOS_ALL),
            _ask("drive", *drive),
            _serve(keys.DATASOURCE_RECORD),
            _alive("datasource"),
        ),
        "trainer": (_put(keys.TRAINER_PROGRESS), _serve(keys.TRAINER_TRAIN), _alive("trainer")),
        "store": (_put(keys.STORE_MANIFOLDS_ALL), _alive("store")),
        "viewer": (_alive("viewer"),),
        "probe": (_put(keys.PROBE_OUT_ALL), _alive("probe")),
        "operator": (operate, wiring),
        "evaluation": (operate, wiring, _ask("drive", *drive)),
        "ros2-node": (_ros_space(ros_domain),),
    }


def everyone() -> tuple[Grant, ...]:
    """What every authenticated user may send: reading."""
    read_queries = tuple(keys.physics_any(op) for op in PHYSICS_READ_OPS)
    return (Grant("read", READ_MESSAGES, (keys.ROOT_ALL,)), _ask("read-query", *read_queries))


#: the users of the system (the services, the two CLI roles, an external ROS 2 node)
USERS: tuple[str, ...] = tuple(grants())
#: the service each service user runs as (``manifolds up --secure``, compose)
SERVICE_USERS = ("store", "physics", "datasource", "trainer", "controller", "ros2", "viewer")


def _rule(rule_id: str, grant: Grant, flow: str) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(grant.messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(grant.key_exprs),
    }


def access_control(ros_domain: int = DEFAULT_ROS_DOMAIN) -> dict[str, Any]:
    """Zenoh's ``access_control`` section: default deny, one subject per username."""
    rules = [_rule("deliver", Grant("deliver", MESSAGES, ("**",)), "egress")]
    rules += [_rule(f"everyone-{g.name}", g, "ingress") for g in everyone()]
    common = ["deliver", *(f"everyone-{g.name}" for g in everyone())]
    subjects, policies = [], []
    for user, own in grants(ros_domain).items():
        ids = [f"{user}-{g.name}" for g in own]
        rules += [_rule(rule_id, g, "ingress") for rule_id, g in zip(ids, own, strict=True)]
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": [*common, *ids], "subjects": [user]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_security(dictionary_file: str, ros_domain: int = DEFAULT_ROS_DOMAIN) -> dict[str, Any]:
    """The router config's security part: who may connect (the ``user:password`` lines of
    ``dictionary_file``) and what each may do."""
    return {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": access_control(ros_domain),
    }


def _dump(value: Any, indent: str = "") -> str:
    # JSON, but a list of plain values or a small object on one line: readable rules
    inner = indent + "  "
    flat = json.dumps(value)
    short = not isinstance(value, dict | list) or len(indent) + len(flat) <= 96
    if short and (
        not isinstance(value, list) or all(not isinstance(v, dict | list) for v in value)
    ):
        return flat
    if isinstance(value, list):
        return "[\n" + ",\n".join(inner + _dump(v, inner) for v in value) + f"\n{indent}]"
    items = (f"{inner}{json.dumps(k)}: {_dump(v, inner)}" for k, v in value.items())
    return "{\n" + ",\n".join(items) + f"\n{indent}}}"


def render_json5(config: dict[str, Any], header: str) -> str:
    """``config`` as a JSON5 file (JSON with a ``//`` comment header)."""
    comment = "".join(f"// {line}".rstrip() + "\n" for line in header.splitlines())
    return comment + _dump(config) + "\n"


COMPOSE_HEADER = (
    "The Zenoh router's config for compose (mounted read-only at /etc/zenoh/router.json5).\n"
    "Generated from shared/keys.py by shared/bus_access.py; do not edit, regenerate:\n"
    "  manifolds secure router-config -o docker/router.json5\n"
    "(tests/shared/test_bus_access.py checks that this file is up to date)."
)


def compose_router_config() -> str:
    return render_json5(router_security(COMPOSE_DICTIONARY), COMPOSE_HEADER)


# --- credentials --------------------------------------------------------------------
def password_file_name(user: str) -> str:
    return f"bus_password_{user}.txt"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def write_credentials(directory: Path, overwrite: bool = False) -> dict[str, Path]:
    """A random password for every user in ``directory`` (``bus_password_<user>.txt``, mode
    0600) and the router's dictionary (``bus_users.txt``); existing files are kept unless
    ``overwrite``. Returns user -> password file."""
    directory.mkdir(parents=True, exist_ok=True)
    files = {user: directory / password_file_name(user) for user in USERS}
    dictionary = directory / DICTIONARY_NAME
    if overwrite or not dictionary.exists() or not all(p.exists() for p in files.values()):
        for path in files.values():
            _write_private(path, secrets.token_urlsafe(24))  # no ':' (the dictionary's separator)
        lines = "".join(f"{u}:{files[u].read_text().strip()}\n" for u in USERS)
        _write_private(dictionary, lines)
    return files


# --- a secured bus on one machine (manifolds up --secure, manifolds demo --secure) ----------
ROUTER_CONFIG_NAME = "router.json5"


@dataclass(frozen=True)
class LocalSecurity:
    """Credentials for every user (made once) and the router's config, in one folder: what
    a launcher on one machine needs to run its children each under its own user.

    :class:`shared.supervisor.Supervisor` applies it to each child it starts (the router
    gets ``MM_ROUTER_CONFIG``, a service its own ``MM_BUS_USERNAME`` / password file);
    the launcher's own session logs in with :meth:`credentials`.
    """

    directory: Path
    files: dict[str, Path]  # user -> password file
    router_config: Path

    @classmethod
    def prepare(cls, directory: Path, written_by: str) -> LocalSecurity:
        """Credentials in ``directory`` (existing ones kept) and the router config for them
        (written anew: it follows shared/keys.py)."""
        directory = Path(directory).resolve()
        files = write_credentials(directory)
        config = directory / ROUTER_CONFIG_NAME
        rules = router_security(str(directory / DICTIONARY_NAME))
        config.write_text(render_json5(rules, f"written by {written_by}"))
        return cls(directory, files, config)

    def credentials(self, user: str) -> dict[str, Any]:
        """``user``'s login as :class:`shared.settings.BusSettings` fields."""
        if user not in self.files:
            raise ValueError(f"no bus user {user!r} (the users are in shared/bus_access.py)")
        return {"username": user, "password_file": self.files[user]}

    def env(self, user: str) -> dict[str, str]:
        """``user``'s login as the environment of a child process."""
        login = self.credentials(user)
        return {"MM_BUS_USERNAME": user, "MM_BUS_PASSWORD_FILE": str(login["password_file"])}

    def router_env(self) -> dict[str, str]:
        return {"MM_ROUTER_CONFIG": str(self.router_config)}
