"""MCAP files of ROS 2 messages: the system's logs and recordings, and imports.

Writing (:class:`McapLog`): hand states, joint targets, demonstrations and control
messages as ROS 2 messages (``shared.ros2_msgs``) with their ``.msg`` schemas, in the
``ros2`` MCAP profile, so Foxglove, Rerun and ``ros2 bag`` open them. Every message is
logged at **simulation time** (log time = publish time = header stamp, in ns):

| topic | type | from |
| --- | --- | --- |
| ``/<hand>/joint_states`` | sensor_msgs/msg/JointState (Shadow names; another task's joints by its own names) | ``mm/hand/<hand>/state`` |
| ``/<hand>/cap/joint_states`` | sensor_msgs/msg/JointState (joint ``cap``) | the same states (cap turning) |
| ``/<hand>/door/joint_states`` | sensor_msgs/msg/JointState (``hinge``, ``latch``) | the same states (door opening) |
| ``/<hand>/target/joint_states`` | sensor_msgs/msg/JointState (Shadow names) | ``mm/hand/<hand>/target``, at the newest state's time |
| ``/demos/<task>/seq_<id>`` | sensor_msgs/msg/JointState (Shadow names) | ``mm/demos/<task>/<id>``, one per posture |
| ``/mm/<key>`` | std_msgs/msg/String (the JSON) | any other key (events, progress) |
| ``/controller/<hand>/{command,phase,stage}`` | JointState / JointState / String | a controller telemetry CSV (:meth:`McapLog.telemetry_csv`) |

A demonstration also gets a metadata record ``mm.demonstration`` (``topic``,
``sequence_id``, ``radius_cm``, ``task``, ``seed``, ``source``) so that an import finds
its radius again.

Reading (:func:`read_joint_state_sequences`): every topic of ``sensor_msgs/msg/JointState``
messages that name all 24 Shadow joints becomes one sequence (times from the header
stamps, postures converted to our order and signs). A file that is not MCAP, is truncated
or holds no such topic raises :class:`McapFormatError` naming the file and the reason.
"""

from __future__ import annotations

import csv
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shared import hand_model as hm
from shared import ros2_msgs as rm
from shared.dataset import Dataset
from shared.errors import InputError
from shared.messages import DemonstrationMessage, HandState

DEMO_METADATA = "mm.demonstration"


class McapFormatError(InputError):
    """An MCAP file that cannot be read as ROS 2 joint states (the message says why)."""


def demo_topic(task: str, sequence_id: int) -> str:
    return f"/demos/{task.replace('-', '_')}/seq_{sequence_id:04d}"


class McapLog:
    """An MCAP file being written (a context manager; :meth:`close` finishes it)."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        hand: str = "rh",
        joint_names: tuple[str, ...] | list[str] | None = None,
    ) -> None:
        """``joint_names``: the task's joints (physics ``info``); the Shadow hand's 24 (or
        None) are written with Shadow's names and signs, any other set as it is."""
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self.hand = hand
        same = joint_names is None or tuple(joint_names) == hm.JOINT_NAMES
        self.names: list[str] | None = None if same else list(joint_names)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._schemas: dict[str, Any] = {}
        self._velocity = rm.VelocityEstimator()
        self.sim_time = 0.0  # the newest hand state's time [s]
        self.counts: dict[str, int] = {}

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._file.closed:
            self._writer.finish()
            self._file.close()

    def _write(self, topic: str, type_name: str, message: dict[str, Any], t: float) -> None:
        schema = self._schemas.get(type_name)
        if schema is None:
            schema = self._schemas[type_name] = self._writer.register_msgdef(
                type_name, rm.msgdef(type_name)
            )
        ns = rm.time_ns(t)
        self._writer.write_message(topic, schema, message, log_time=ns, publish_time=ns)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    # --- what the system publishes ----------------------------------------------------
    def hand_state(self, state: HandState) -> None:
        self.sim_time = max(self.sim_time, state.t)
        velocity = self._velocity.update(state)
        self._write(
            f"/{self.hand}/joint_states",
            rm.JOINT_STATE,
            rm.joint_state(state.t, np.asarray(state.q), velocity, names=self.names),
            state.t,
        )
        if state.cap_angle is not None:
            velocity_cap = state.cap_velocity if state.cap_velocity is not None else 0.0
            self._write(
                f"/{self.hand}/cap/joint_states",
                rm.JOINT_STATE,
                rm.cap_state(state.t, state.cap_angle, velocity_cap),
                state.t,
            )
        if state.door is not None:
            door = {
                "header": {"stamp": rm.stamp(state.t), "frame_id": ""},
                "name": ["hinge", "latch"],
                "position": [state.door.hinge, state.door.latch],
                "velocity": [],
                "effort": [],
            }
            self._write(f"/{self.hand}/door/joint_states", rm.JOINT_STATE, door, state.t)

    def target(self, q: np.ndarray) -> None:
        t = self.sim_time
        msg = rm.joint_state(t, q, names=self.names)
        self._write(f"/{self.hand}/target/joint_states", rm.JOINT_STATE, msg, t)

    def demonstration(self, msg: DemonstrationMessage, task: str, t0: float | None = None) -> str:
        """One JointState per posture at ``t0 + time_s`` (``t0``: the newest sim time)."""
        topic = demo_topic(task, msg.sequence_id)
        start = self.sim_time if t0 is None else t0
        for t, q in zip(msg.time_s, msg.postures, strict=True):
            self._write(topic, rm.JOINT_STATE, rm.joint_state(start + t, np.asarray(q)), start + t)
        if msg.cap_angle:
            for t, a in zip(msg.time_s, msg.cap_angle, strict=True):
                self._write(
                    topic + "/cap", rm.JOINT_STATE, rm.cap_state(start + t, a, 0.0), start + t
                )
        self._writer.add_metadata(
            DEMO_METADATA,
            {
                "topic": topic,
                "sequence_id": str(msg.sequence_id),
                "radius_cm": repr(float(msg.radius_cm)),
                "task": task,
                "seed": str(msg.seed),
                "source": msg.source,
            },
        )
        return topic

    def telemetry_csv(self, path: str | os.PathLike[str]) -> int:
        """The controller's per-sample telemetry CSV (``TurnRequest.telemetry``), at its own
        simulation times: the command as ``/controller/<hand>/command`` (JointState, Shadow
        names), phase and radius as ``/controller/<hand>/phase`` (JointState with joints
        ``phase`` [0..1] and ``radius_cm``), the stage as ``/controller/<hand>/stage``
        (std_msgs/String, when it changes). Returns the number of rows."""
        path = Path(path)
        try:
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise McapFormatError(
                f"{path}: cannot read the telemetry ({exc})", "telemetry"
            ) from None
        cmd_cols = [f"cmd_{n}" for n in hm.JOINT_NAMES]
        if not rows or any(
            c not in rows[0] for c in ("stage", "t", "phase", "radius_cm", *cmd_cols)
        ):
            raise McapFormatError(
                f"{path}: not a controller telemetry CSV (needs stage, t, phase, radius_cm, cmd_<joint>)",
                "telemetry",
            )
        base = f"/controller/{self.hand}"
        stage = None
        for i, row in enumerate(rows):
            try:
                t = float(row["t"])
                cmd = np.array([float(row[c]) for c in cmd_cols])
                phase, radius = float(row["phase"]), float(row["radius_cm"])
                self._write(f"{base}/command", rm.JOINT_STATE, rm.joint_state(t, cmd), t)
            except (TypeError, ValueError) as exc:
                raise McapFormatError(f"{path}: row {i + 2}: {exc}", "telemetry") from None
            scalars = {
                "header": {"stamp": rm.stamp(t), "frame_id": ""},
                "name": ["phase", "radius_cm"],
                "position": [phase, radius],
                "velocity": [],
                "effort": [],
            }
            self._write(f"{base}/phase", rm.JOINT_STATE, scalars, t)
            if row["stage"] != stage:
                stage = row["stage"]
                self._write(f"{base}/stage", rm.STRING, {"data": stage}, t)
            self.sim_time = max(self.sim_time, t)
        return len(rows)

    def text(self, key: str, payload: bytes) -> None:
        """A control message (JSON) as std_msgs/String on ``/mm/<key without mm/>``."""
        topic = "/" + key if key.startswith("mm/") else "/mm/" + key
        self._write(topic, rm.STRING, {"data": payload.decode("utf-8", "replace")}, self.sim_time)


def write_dataset(dataset: Dataset, path: str | os.PathLike[str]) -> Path:
    """A dataset as MCAP: each demonstration on its own topic, one after the other in time."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    t0 = 0.0
    with McapLog(tmp) as log:
        for seq in dataset.sequences:
            msg = DemonstrationMessage.from_demonstration(seq)
            log.demonstration(msg, dataset.task, t0)
            t0 += float(seq.time_s[-1]) + 1.0
    os.replace(tmp, path)
    return path


# --- reading ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointStateSequence:
    """The JointState messages of one topic: times (n,) [s], postures (n, 24) [rad, ours]."""

    topic: str
    t: np.ndarray
    q: np.ndarray
    metadata: dict[str, str]
    cap_angle: np.ndarray | None = None


def _fail(path: Path, reason: str) -> McapFormatError:
    return McapFormatError(f"{path}: {reason}", "path")


def read_joint_state_sequences(path: str | os.PathLike[str]) -> list[JointStateSequence]:
    """Every topic of 24-joint ``sensor_msgs/msg/JointState`` messages of an MCAP file."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if head != b"\x89MCAP0\r\n":
                raise _fail(path, f"not an MCAP file (it starts {head[:8]!r})")
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(8, size - 8))
            if size < 16 or f.read(8) != b"\x89MCAP0\r\n":
                raise _fail(
                    path,
                    f"truncated MCAP file ({size} bytes, no end magic): was the recording cut off?",
                )
            f.seek(0)
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None:
                raise _fail(path, "the MCAP file has no summary section (truncated?)")
            metadata = {}
            for rec in reader.iter_metadata():
                if rec.name == DEMO_METADATA and "topic" in rec.metadata:
                    metadata[rec.metadata["topic"]] = dict(rec.metadata)
            stamps: dict[str, list[float]] = {}
            postures: dict[str, list[np.ndarray]] = {}
            caps: dict[str, list[float]] = {}
            problems: dict[str, str] = {}
            types = {
                ch.topic: summary.schemas[ch.schema_id].name
                for ch in summary.channels.values()
                if ch.schema_id in summary.schemas
            }
            # Decode only the CDR JointState channels: others (images, JSON, protobuf) may
            # have no decoder here and are not ours to read.
            wanted = [
                ch.topic
                for ch in summary.channels.values()
                if ch.message_encoding == "cdr"
                and ch.schema_id in summary.schemas
                and summary.schemas[ch.schema_id].name in (rm.JOINT_STATE, "sensor_msgs/JointState")
                and summary.schemas[ch.schema_id].encoding == "ros2msg"
            ]
            messages = reader.iter_decoded_messages(topics=wanted) if wanted else ()
            for _schema, channel, message, ros in messages:
                topic = channel.topic
                t = rm.stamp_seconds(ros.header.stamp) or message.log_time * 1e-9
                names = list(ros.name)
                if names == [rm.CAP_JOINT]:
                    caps.setdefault(topic.removesuffix("/cap"), []).append(float(ros.position[0]))
                    continue
                try:
                    q = rm.positions_in_our_order(names, list(ros.position))
                except ValueError as exc:
                    problems.setdefault(topic, str(exc))
                    continue
                stamps.setdefault(topic, []).append(t)
                postures.setdefault(topic, []).append(q)
    except McapFormatError:
        raise
    except OSError as exc:
        raise _fail(path, f"cannot read ({exc})") from None
    except (McapError, struct.error, EOFError, ValueError, KeyError, IndexError) as exc:
        raise _fail(
            path, f"not a complete MCAP file of ROS 2 messages ({type(exc).__name__}: {exc})"
        ) from None
    if not postures:
        seen = ", ".join(f"{k} ({v})" for k, v in sorted(types.items())) or "none"
        why = "; ".join(f"{k}: {v}" for k, v in problems.items())
        raise _fail(
            path,
            f"no topic of sensor_msgs/msg/JointState with the 24 Shadow joints (topics: {seen})"
            + (f"; {why}" if why else ""),
        )
    out = []
    for topic in sorted(postures):
        t = np.asarray(stamps[topic])
        order = np.argsort(t, kind="stable")
        cap = caps.get(topic)
        cap_arr = np.asarray(cap)[order] if cap is not None and len(cap) == len(t) else None
        out.append(
            JointStateSequence(
                topic,
                t[order],
                np.asarray(postures[topic])[order],
                metadata.get(topic, {}),
                cap_arr,
            )
        )
    return out


def text_messages(path: str | os.PathLike[str], topic: str) -> list[Any]:
    """The JSON of every std_msgs/String on ``topic`` (for tests and tools)."""
    from mcap_ros2.reader import read_ros2_messages

    return [json.loads(m.ros_msg.data) for m in read_ros2_messages(str(path), topics=[topic])]


__all__ = [
    "DEMO_METADATA",
    "JointStateSequence",
    "McapFormatError",
    "McapLog",
    "demo_topic",
    "read_joint_state_sequences",
    "write_dataset",
]
