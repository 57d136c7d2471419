"""Message schemas and codecs: the one definition of what travels on the bus.

Two encodings are used (docs/messages.md has the table):

* hot path: a joint vector is raw little-endian float64, the task's joints in its
  order (24 in :data:`shared.hand_model.JOINT_NAMES` order, 192 bytes, for cap turning);
* control and query messages: UTF-8 JSON validated by pydantic models.

Every decoder raises :class:`MessageError` (an ``InputError``) with a short
reason; services count and drop a bad message, or answer a bad request with an
error reply naming the field. Schemas live in one submodule per domain
(``core``, ``physics``, ``trainer``, ``demos``, ``controller``, ``store``); the
ones most modules need are re-exported here.
"""

from shared.messages.core import (
    ENCODING_JOINTS,
    ENCODING_JSON,
    ENCODING_PNG,
    JOINT_VECTOR_BYTES,
    ErrorReply,
    FiniteFloat,
    Joints,
    JointTarget,
    Message,
    MessageError,
    Posture,
    Request,
    RequestError,
    decode_joints,
    decode_joints_any,
    encode_joints,
)
from shared.messages.physics import (
    FingertipContact,
    HandState,
    PhysicsEvent,
    PhysicsInfo,
    RenderRequest,
    ResetRequest,
    SceneDescription,
    StepReply,
    StepRequest,
)
from shared.messages.store import ManifoldAnnouncement
from shared.messages.trainer import DemonstrationMessage, TrainProgress, TrainReply, TrainRequest

__all__ = [
    "ENCODING_JOINTS",
    "ENCODING_JSON",
    "ENCODING_PNG",
    "JOINT_VECTOR_BYTES",
    "DemonstrationMessage",
    "ErrorReply",
    "FingertipContact",
    "FiniteFloat",
    "HandState",
    "JointTarget",
    "Joints",
    "Posture",
    "ManifoldAnnouncement",
    "PhysicsEvent",
    "PhysicsInfo",
    "RenderRequest",
    "Request",
    "RequestError",
    "ResetRequest",
    "SceneDescription",
    "StepReply",
    "StepRequest",
    "Message",
    "MessageError",
    "TrainProgress",
    "TrainReply",
    "TrainRequest",
    "decode_joints",
    "decode_joints_any",
    "encode_joints",
]
