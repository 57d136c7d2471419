"""MCAP recordings of ``sensor_msgs/msg/JointState`` (Shadow names) as demonstrations.

A user with a real glove or a real Shadow hand brings their own recordings this way:
every topic of JointState messages naming all 24 Shadow joints (``rh_WRJ2`` ...
``rh_THJ1``, any order, other names ignored; Shadow's signs, docs/messages.md) is one
demonstration, its times taken from the header stamps (the log time if a stamp is zero).
A file written by this system (``manifolds log``, ``manifolds record --format mcap``)
carries ``mm.demonstration`` metadata per demonstration: then only those topics are
imported, with their radius; otherwise every such topic is, at ``radius_cm``.

The joint states are taken as the physics-corrected postures (a real hand's are); each
is sampled evenly to ``samples`` postures (all if fewer). No transport here.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from shared import hand_model as hm
from shared.dataset import Dataset, Demonstration
from shared.errors import InputError
from shared.mcap_log import JointStateSequence, McapFormatError, read_joint_state_sequences

DEMONSTRATOR_VERSION = "mcap-import-1"


class McapImportError(InputError):
    """An MCAP recording that cannot become demonstrations (names the file and topic)."""


def select(
    sequences: list[JointStateSequence], topics: Sequence[str] | None = None
) -> list[JointStateSequence]:
    if topics:
        by_topic = {s.topic: s for s in sequences}
        missing = [t for t in topics if t not in by_topic]
        if missing:
            raise McapImportError(
                f"no JointState topic {', '.join(missing)} (found: {', '.join(by_topic)})",
                "topics",
            )
        return [by_topic[t] for t in topics]
    ours = [s for s in sequences if s.metadata]
    return ours or sequences


def to_demonstration(
    seq: JointStateSequence,
    sequence_id: int,
    radius_cm: float | None,
    samples: int | None,
    where: str = "",
) -> Demonstration:
    label = f"{where}{seq.topic}"
    radius = seq.metadata.get("radius_cm")
    r = float(radius) if radius is not None else radius_cm
    if r is None:
        raise McapImportError(f"{label}: the file does not say the cap radius: give one", "radius")
    t = np.asarray(seq.t, dtype=np.float64)
    if len(t) < 2:
        raise McapImportError(f"{label}: needs at least 2 joint states, has {len(t)}", "path")
    if np.any(np.diff(t) <= 0):
        raise McapImportError(f"{label}: the header stamps are not strictly increasing", "path")
    for i, q in enumerate(seq.q):
        try:
            hm.check_target(q)
        except ValueError as exc:
            raise McapImportError(f"{label}: joint state {i}: {exc}", "path") from None
    n = len(t) if samples is None else min(samples, len(t))
    idx = np.unique(np.round(np.linspace(0, len(t) - 1, n)).astype(int))
    cap = (
        np.zeros(len(idx))
        if seq.cap_angle is None
        else np.asarray(seq.cap_angle)[idx] - seq.cap_angle[0]
    )
    return Demonstration(
        sequence_id=sequence_id,
        radius_cm=r,
        postures=hm.clamp_to_ranges(seq.q[idx]),
        time_s=t[idx] - t[0],
        cap_angle=cap,
        seed=int(seq.metadata.get("seed", 0)),
        source="mcap",
    )


def import_mcap(
    paths: Sequence[str | os.PathLike[str]],
    radius_cm: float | Sequence[float | None] | None = None,
    samples: int | None = 40,
    topics: Sequence[str] | None = None,
    task: str = "cap-turning",
) -> Dataset:
    """Every selected JointState topic of the files as one demonstration (ids 0.. in order).

    ``radius_cm``: for topics without ``mm.demonstration`` metadata, one radius for all
    files or one per file.
    """
    if radius_cm is None or isinstance(radius_cm, int | float):
        radii = [radius_cm] * len(paths)
    else:
        radii = list(radius_cm)
        if len(radii) != len(paths):
            raise McapImportError(f"{len(paths)} files but {len(radii)} radii", "radius")
    demos: list[Demonstration] = []
    for path, radius in zip(paths, radii, strict=True):
        try:
            seqs = select(read_joint_state_sequences(path), topics)
        except McapFormatError as exc:
            raise McapImportError(str(exc), "path") from None
        for seq in seqs:
            demos.append(to_demonstration(seq, len(demos), radius, samples, f"{path}: "))
    return Dataset(
        demos, task=task, seed=None, demonstrator_version=DEMONSTRATOR_VERSION, created=""
    )
