"""Every Zenoh key expression of the system, built from one root.

Services and clients import these functions; no key is spelled anywhere else.
docs/messages.md documents each one (a test checks that every key here is there).
"""

from __future__ import annotations

import re

from shared.tasks.cap_turning import TASK as DEFAULT_TASK

ROOT = "mm"
DEFAULT_HAND = "rh"

#: one chunk of a key expression: a hand, task, service, instance or manifold name
CHUNK_PATTERN = r"^[A-Za-z0-9_.\-]+$"
#: a manifold name: a key chunk that starts with a letter or digit, at most 64 characters
#: (it is also a store name and a URL path segment)
MANIFOLD_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"
_CHUNK = re.compile(CHUNK_PATTERN)


def _chunk(value: str, what: str) -> str:
    """Reject values that would change the key's structure (``/``, wildcards, ``$``)."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise ValueError(f"{what} must match [A-Za-z0-9_.-]+, got {value!r}")
    return value


# --- liveliness -------------------------------------------------------------
def alive(service: str, instance: str) -> str:
    return f"{ROOT}/alive/{_chunk(service, 'service')}/{_chunk(instance, 'instance')}"


ALIVE_ALL = f"{ROOT}/alive/**"


def alive_any(service: str) -> str:
    """Every instance of ``service``: ``mm/alive/<service>/*``."""
    return f"{ROOT}/alive/{_chunk(service, 'service')}/*"


def parse_alive(key: str) -> tuple[str, str]:
    """``mm/alive/<service>/<instance>`` -> (service, instance)."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "alive":
        raise ValueError(f"not a liveliness key: {key!r}")
    return parts[2], parts[3]


# --- hand (hot path) ----------------------------------------------------------
def hand_target(hand: str = DEFAULT_HAND) -> str:
    return f"{ROOT}/hand/{_chunk(hand, 'hand')}/target"


def hand_state(hand: str = DEFAULT_HAND) -> str:
    return f"{ROOT}/hand/{_chunk(hand, 'hand')}/state"


# --- physics ------------------------------------------------------------------
def physics(hand: str, op: str) -> str:
    if op not in PHYSICS_OPS:
        raise ValueError(f"unknown physics operation {op!r}; one of {sorted(PHYSICS_OPS)}")
    return f"{ROOT}/physics/{_chunk(hand, 'hand')}/{op}"


PHYSICS_OPS = frozenset({"reset", "info", "render", "step", "events", "lease"})


def physics_any(op: str) -> str:
    """``op`` of every physics service, whatever its hand: ``mm/physics/*/<op>``
    (a query of ``info`` finds the hands there are)."""
    if op not in PHYSICS_OPS:
        raise ValueError(f"unknown physics operation {op!r}; one of {sorted(PHYSICS_OPS)}")
    return f"{ROOT}/physics/*/{op}"


def physics_reset(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "reset")


def physics_info(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "info")


def physics_render(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "render")


def physics_step(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "step")


def physics_lease(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "lease")


def physics_events(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "events")


# --- datasource ---------------------------------------------------------------
DATASOURCE_RECORD = f"{ROOT}/datasource/record"
DEMOS_ALL = f"{ROOT}/demos/**"


def demo(task: str, sequence_id: int) -> str:
    if not isinstance(sequence_id, int) or sequence_id < 0:
        raise ValueError(f"sequence_id must be a non-negative int, got {sequence_id!r}")
    return f"{ROOT}/demos/{_chunk(task, 'task')}/{sequence_id}"


def demos_any(task: str) -> str:
    """Every demonstration and the completion message of ``task``: ``mm/demos/<task>/*``."""
    return f"{ROOT}/demos/{_chunk(task, 'task')}/*"


def demos_done(task: str) -> str:
    return f"{ROOT}/demos/{_chunk(task, 'task')}/done"


# --- trainer ------------------------------------------------------------------
TRAINER_TRAIN = f"{ROOT}/trainer/train"
TRAINER_PROGRESS = f"{ROOT}/trainer/progress"

# --- store --------------------------------------------------------------------
STORE_MANIFOLDS_ALL = f"{ROOT}/store/manifolds/*"


def store_manifold(name: str) -> str:
    return f"{ROOT}/store/manifolds/{_chunk(name, 'manifold name')}"


# --- controller ---------------------------------------------------------------
def controller_turn(hand: str = DEFAULT_HAND) -> str:
    return f"{ROOT}/controller/{_chunk(hand, 'hand')}/turn"


# --- the launcher (`manifolds up`) -----------------------------------------------
UP_STATUS = f"{ROOT}/up/status"


# --- probe (foundation smoke-test participant) ---------------------------------
def probe_in(instance: str) -> str:
    return f"{ROOT}/probe/{_chunk(instance, 'instance')}/in"


def probe_out(instance: str) -> str:
    return f"{ROOT}/probe/{_chunk(instance, 'instance')}/out"


# --- ROS 2 (rmw_zenoh's key expressions, ros2/rmw_zenoh docs/design.md) ----------------------
# These live outside the mm/ root: they are what a ROS 2 node on rmw_zenoh publishes,
# subscribes and declares, and the bridge (services/ros2) speaks them.
ROS2_LIVELINESS_ROOT = "@ros2_lv"
ROS2_ENTITY_KINDS = frozenset({"NN", "MP", "MS", "SS", "SC"})
_ROS2_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")
_ROS2_TYPE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/(msg|srv)/[A-Z][A-Za-z0-9]*$")
_ROS2_HASH = re.compile(r"^(RIHS01_[0-9a-f]{64}|TypeHashNotSupported)$")


def ros2_name(name: str, what: str = "topic") -> str:
    """A fully qualified ROS 2 name (``/rh/joint_states``); ValueError for anything else."""
    if not isinstance(name, str) or not _ROS2_NAME.match(name):
        raise ValueError(
            f"{what} must be a fully qualified ROS 2 name like /rh/joint_states, got {name!r}"
        )
    return name


def ros2_mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%`` (``/`` alone is ``%``)."""
    return name.replace("/", "%")


def ros2_dds_type(type_name: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    if not isinstance(type_name, str) or not _ROS2_TYPE.match(type_name):
        raise ValueError(f"a ROS 2 type name looks like pkg/msg/Name, got {type_name!r}")
    pkg, kind, name = type_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def _ros2_hash(type_hash: str) -> str:
    if not isinstance(type_hash, str) or not _ROS2_HASH.match(type_hash):
        raise ValueError(
            f"a type hash is RIHS01_<64 hex> or TypeHashNotSupported, got {type_hash!r}"
        )
    return type_hash


def _domain(domain_id: int) -> str:
    if not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be an int in 0..232, got {domain_id!r}")
    return str(domain_id)


def ros2_topic(domain_id: int, topic: str, type_name: str, type_hash: str) -> str:
    """The data key of a topic: ``<domain>/<name without the outer slashes>/<dds type>/<hash>``."""
    name = ros2_name(topic).strip("/")
    return f"{_domain(domain_id)}/{name}/{ros2_dds_type(type_name)}/{_ros2_hash(type_hash)}"


def ros2_qos(
    *,
    depth: int = 10,
    best_effort: bool = False,
    transient_local: bool = False,
    keep_all: bool = False,
) -> str:
    """rmw_zenoh's compact QoS (``qos_to_keyexpr``): each field equal to rmw_zenoh's default
    (reliable, volatile, keep-last, depth 42, infinite deadline / lifespan / lease,
    automatic liveliness) is left empty; the numbers are the ``rmw_qos_*_policy_e`` values.
    ``depth=10``, the rest default: ``::,10:,:,:,,``."""
    if not isinstance(depth, int) or depth < 0:
        raise ValueError(f"depth must be an int >= 0, got {depth!r}")
    depth = depth or 42  # rmw_zenoh's choice for depth 0
    reliability = "2" if best_effort else ""
    durability = "1" if transient_local else ""
    history = "2" if keep_all else ""
    depth_s = "" if depth == 42 else str(depth)
    return f"{reliability}:{durability}:{history},{depth_s}:,:,:,,"


def ros2_node_token(
    domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/"
) -> str:
    """``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>`` (mangled)."""
    _chunk(zid, "zid")
    _chunk(node, "node name")
    return (
        f"{ROS2_LIVELINESS_ROOT}/{_domain(domain_id)}/{zid}/{int(node_id)}/{int(node_id)}/NN/"
        f"{ros2_mangle(enclave)}/{ros2_mangle(namespace)}/{node}"
    )


def ros2_entity_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node: str,
    topic: str,
    type_name: str,
    type_hash: str,
    qos: str,
    enclave: str = "/",
) -> str:
    """A publisher's (``MP``), subscription's (``MS``), service's or client's token:
    ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``.
    """
    if kind not in ROS2_ENTITY_KINDS - {"NN"}:
        raise ValueError(f"entity kind must be MP, MS, SS or SC, got {kind!r}")
    _chunk(zid, "zid")
    _chunk(node, "node name")
    return (
        f"{ROS2_LIVELINESS_ROOT}/{_domain(domain_id)}/{zid}/{int(node_id)}/{int(entity_id)}/{kind}/"
        f"{ros2_mangle(enclave)}/{ros2_mangle(namespace)}/{node}/"
        f"{ros2_mangle(ros2_name(topic))}/{ros2_dds_type(type_name)}/{_ros2_hash(type_hash)}/{qos}"
    )


def ros2_liveliness_all(domain_id: int) -> str:
    """Every ROS 2 entity of a domain: ``@ros2_lv/<domain>/**``."""
    return f"{ROS2_LIVELINESS_ROOT}/{_domain(domain_id)}/**"


# --- wildcards over every hand / instance (access-control rules, shared/bus_access.py) -----
ROOT_ALL = f"{ROOT}/**"
HAND_TARGET_ALL = f"{ROOT}/hand/*/target"
HAND_STATE_ALL = f"{ROOT}/hand/*/state"
CONTROLLER_TURN_ALL = f"{ROOT}/controller/*/turn"
PROBE_IN_ALL = f"{ROOT}/probe/*/in"
PROBE_OUT_ALL = f"{ROOT}/probe/*/out"


def ros2_data_all(domain_id: int) -> str:
    """Every ROS 2 topic and service of a domain: ``<domain>/**``."""
    return f"{_domain(domain_id)}/**"


def documented_examples() -> list[str]:
    """One concrete key per family, with the default hand/task (used by the docs test)."""
    return [
        f"{ROOT}/alive/<service>/<instance>",
        hand_target(),
        hand_state(),
        *(physics(DEFAULT_HAND, op) for op in sorted(PHYSICS_OPS)),
        DATASOURCE_RECORD,
        demo(DEFAULT_TASK, 0).rsplit("/", 1)[0] + "/<sequence-id>",
        demos_done(DEFAULT_TASK),
        TRAINER_TRAIN,
        TRAINER_PROGRESS,
        f"{ROOT}/store/manifolds/<name>",
        controller_turn(),
        UP_STATUS,
        f"{ROOT}/probe/<instance>/in",
        f"{ROOT}/probe/<instance>/out",
    ]
