"""Core codecs and the JSON message base class."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError

from shared import keys
from shared.errors import InputError
from shared.hand_model import N_JOINTS

JOINT_VECTOR_DTYPE = np.dtype("<f8")
JOINT_VECTOR_BYTES = N_JOINTS * JOINT_VECTOR_DTYPE.itemsize

ENCODING_JOINTS = "application/octet-stream"
ENCODING_JSON = "application/json"
ENCODING_PNG = "image/png"

FiniteFloat = Annotated[float, Field(allow_inf_nan=False), Strict()]
Joints = Annotated[list[FiniteFloat], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
#: the longest posture any task may have (its dimension is the task's: shared.tasks)
MAX_POSTURE_DIM = 64
#: a posture of any task [rad]; services check its length against their task
Posture = Annotated[list[FiniteFloat], Field(min_length=1, max_length=MAX_POSTURE_DIM)]
#: a hand, task or other key chunk (shared.keys)
KeyChunk = Annotated[str, Field(pattern=keys.CHUNK_PATTERN, min_length=1, max_length=100)]
#: a manifold name: store name, key chunk and URL path segment
ManifoldName = Annotated[str, Field(pattern=keys.MANIFOLD_NAME_PATTERN, max_length=64)]


#: the largest JSON message or request a decoder looks at [bytes]; a message type that
#: needs more (demonstrations, step requests and replies) says so in ``max_bytes``
MAX_MESSAGE_BYTES = 1 << 20
#: the deepest JSON nesting any decoder accepts: pydantic-core's parser (jiter, in Rust)
#: refuses deeper documents with "recursion limit exceeded", before any Python object is
#: built, so nesting can never recurse in Python (tests/shared/test_messages.py checks it)
MAX_JSON_DEPTH = 200


class MessageError(InputError):
    """A payload that cannot be decoded into the expected message."""


def check_size(size: int, limit: int, what: str, error: type[MessageError] = MessageError) -> None:
    """Refuse a payload by its size alone, before anything parses it."""
    if size > limit:
        raise error(f"{what}: payload of {size} bytes is larger than the limit of {limit} bytes")


# --- hot path: joint vectors ----------------------------------------------------
def encode_joints(q: Any, n: int = N_JOINTS) -> bytes:
    """``n`` joint angles [rad] (the task's posture dimension; 24 for the Shadow hand)
    -> ``8 n`` bytes of little-endian float64."""
    arr = np.asarray(q, dtype=JOINT_VECTOR_DTYPE)
    if arr.shape != (n,):
        raise MessageError(f"joint vector must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MessageError("joint vector contains NaN or infinity")
    return arr.tobytes()


def decode_joints(payload: bytes, n: int = N_JOINTS) -> np.ndarray:
    """``8 n`` bytes of little-endian float64 -> (n,) float64 array (finite)."""
    size = n * JOINT_VECTOR_DTYPE.itemsize
    if len(payload) != size:
        raise MessageError(
            f"joint vector must be {size} bytes ({n} x float64 LE), got {len(payload)} bytes"
        )
    arr = np.frombuffer(payload, dtype=JOINT_VECTOR_DTYPE).astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise MessageError("joint vector contains NaN or infinity")
    return arr


def decode_joints_any(payload: bytes, n: int = N_JOINTS) -> np.ndarray:
    """A joint vector of ``n`` values sent raw or as JSON ``{"q": [...]}`` (for
    hand-typed clients).

    JSON is recognised by content, since some clients (zenoh-cli put) send no
    encoding; a raw float64 vector is never a valid JSON object.
    """
    stripped = payload.lstrip()
    if stripped[:1] == b"{":
        try:
            q = np.asarray(JointTarget.decode(payload).q, dtype=np.float64)
        except MessageError:
            if len(payload) != n * JOINT_VECTOR_DTYPE.itemsize:
                raise
        else:
            if q.shape != (n,):
                raise MessageError(f"joint vector must have {n} values, got {q.size}")
            return q
    return decode_joints(payload, n)


# --- JSON messages ----------------------------------------------------------------
class Message(BaseModel):
    """Base of every JSON message: strict, no unknown fields, finite floats."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=False)
    kind: ClassVar[str] = "message"
    #: payloads larger than this are refused unparsed [bytes]
    max_bytes: ClassVar[int] = MAX_MESSAGE_BYTES

    def encode(self) -> bytes:
        return self.model_dump_json().encode()

    @classmethod
    def decode(cls, payload: bytes | str) -> Self:
        check_size(len(payload), cls.max_bytes, f"invalid {cls.__name__}")
        try:
            return cls.model_validate_json(payload)
        except ValidationError as exc:
            raise MessageError(f"invalid {cls.__name__}: {_first_error(exc)}") from None


def _first_error(exc: ValidationError) -> str:
    errors = exc.errors(include_url=False, include_input=False)
    parts = []
    for err in errors[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "<body>"
        parts.append(f"{loc}: {err.get('msg')}")
    more = f" (+{len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


class ErrorReply(Message):
    """What a queryable answers (with ``reply_err``) to a request it refuses."""

    error: str
    field: str | None = None


class JointTarget(Message):
    """JSON form of a joint target, ``{"q": [floats]}`` [rad] (the task's dimension)."""

    q: Posture


# --- requests to queryables ---------------------------------------------------------
class RequestError(MessageError):
    """A request that fails validation; ``field`` names the offending field (or None)."""

    @classmethod
    def of(cls, exc: ValidationError) -> RequestError:
        """The first error of a pydantic validation, naming its field."""
        err = exc.errors(include_url=False, include_input=False)[0]
        field = ".".join(str(p) for p in err.get("loc", ())) or None
        if err.get("type") == "json_invalid":
            return cls(f"request is not valid JSON: {err.get('msg')}")
        if err.get("type") == "model_type":
            return cls("request must be a JSON object")
        return cls(f"{field or '<body>'}: {err.get('msg')}", field)


class Request(Message):
    """Base of the physics requests: decoding names the first bad field."""

    @classmethod
    def parse(cls, payload: bytes | str | None) -> Self:
        """Decode a request; an empty payload means "all defaults"."""
        if payload is None:
            payload = b"{}"
        if isinstance(payload, str):
            payload = payload.encode()
        check_size(len(payload), cls.max_bytes, "request", RequestError)
        if not payload.strip():
            payload = b"{}"
        try:
            return cls.model_validate_json(payload)
        except ValidationError as exc:
            raise RequestError.of(exc) from None

    @classmethod
    def build(cls, **fields: Any) -> Self:
        """The request from Python values, validated as on the bus (same RequestError)."""
        try:
            return cls.model_validate(fields)
        except ValidationError as exc:
            raise RequestError.of(exc) from None
