"""DAPG's human door demonstrations as demonstration messages (``source: dapg``).

Each demonstration keeps the person's commanded postures (its normalised actions mapped
as the env maps them, 28 joints), its door position (the task's parameters) and the
hinge and latch it recorded; with ``replay`` its actions are run from its own start
through a lockstep physics of the task and the postures, hinge and latch are the
physics-corrected ones (what the paper did with its glove recordings).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shared.dapg import DapgDemo
from shared.door_sim import target_from_action
from shared.messages.physics import DoorResetRequest
from shared.messages.trainer import DemonstrationMessage
from shared.physics_client import PhysicsClient
from shared.tasks import door_opening as door

OBS_LATCH, OBS_HINGE = 27, 28


def messages(
    demos: Sequence[DapgDemo], physics: PhysicsClient | None = None
) -> list[DemonstrationMessage]:
    out = []
    for i, d in enumerate(demos):
        targets = target_from_action(d.actions)
        if physics is None:
            postures, hinge, latch = (
                targets,
                d.observations[:, OBS_HINGE],
                d.observations[:, OBS_LATCH],
            )
            source = "dapg-human"
        else:
            physics.reset(DoorResetRequest(
                door_pos=[float(v) for v in d.door_pos],
                q=door.SPEC.clamp(d.init_qpos[: door.SPEC.posture_dim]).tolist(),
            ))  # fmt: skip
            states = physics.step(targets, door.FRAME_SKIP)
            postures = np.array([s.q for s in states])
            hinge = np.array([s.door.hinge for s in states])
            latch = np.array([s.door.latch for s in states])
            source = "dapg-replayed"
        out.append(DemonstrationMessage(
            sequence_id=i,
            postures=np.asarray(postures).tolist(),
            time_s=(np.arange(len(targets)) * door.STEP_S).tolist(),
            params=dict(zip(door.DOOR_POS_NAMES, map(float, d.door_pos), strict=True)),
            signals={"hinge": np.asarray(hinge).tolist(), "latch": np.asarray(latch).tolist()},
            source=source,
        ))  # fmt: skip
    return out


__all__ = ["messages"]
