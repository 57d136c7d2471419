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


PHYSICS_OPS = frozenset({"reset", "info", "render", "step", "events"})


def physics_reset(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "reset")


def physics_info(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "info")


def physics_render(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "render")


def physics_step(hand: str = DEFAULT_HAND) -> str:
    return physics(hand, "step")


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


# --- probe (foundation smoke-test participant) ---------------------------------
def probe_in(instance: str) -> str:
    return f"{ROOT}/probe/{_chunk(instance, 'instance')}/in"


def probe_out(instance: str) -> str:
    return f"{ROOT}/probe/{_chunk(instance, 'instance')}/out"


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
        f"{ROOT}/probe/<instance>/in",
        f"{ROOT}/probe/<instance>/out",
    ]
