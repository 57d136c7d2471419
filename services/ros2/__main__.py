"""``python -m services.ros2``: the hand as a ROS 2 node on rmw_zenoh, through the same router.

No ROS install and no DDS: it speaks rmw_zenoh's wire format directly (ros2/rmw_zenoh
``docs/design.md``; keys in ``shared/keys.py``, attachment and CDR in
``shared/rmw_zenoh.py``). For a ROS 2 (Jazzy or later) node on ``rmw_zenoh_cpp``
connected to the same router it is node ``/mm_bridge`` that

* publishes ``/rh/joint_states`` and ``/rh/cap/joint_states`` (``sensor_msgs/msg/JointState``,
  Shadow names, stamps = simulation time) from ``mm/hand/rh/state``, and ``/clock``
  (``rosgraph_msgs/msg/Clock``, the simulation time, for nodes with ``use_sim_time``);
* subscribes ``/rh/joint_command`` (``std_msgs/msg/Float64MultiArray``, 24 values) and
  ``/rh_trajectory_controller/command`` (``trajectory_msgs/msg/JointTrajectory``, one
  point) and forwards each valid command to ``mm/hand/rh/target``; a bad one is logged,
  counted and dropped.

Discovery: the node (``NN``), publisher (``MP``) and subscription (``MS``) liveliness
tokens under ``@ros2_lv/<domain>/...``; and ``mm/alive/ros2/<instance>`` for this system.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

import zenoh

from services.ros2.bridge import Bridge, CommandError
from services.ros2.settings import Ros2Settings
from shared import bus, keys
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm
from shared.messages import HandState, encode_joints
from shared.physics_client import LeaseKeeper, PhysicsClient
from shared.settings import BusSettings, load_or_fail

log = logging.getLogger("mm.ros2")


class Ros2Publisher:
    """One rmw_zenoh publisher: its liveliness token, GID, sequence numbers and attachment."""

    def __init__(self, session: zenoh.Session, token_key: str, data_key: str) -> None:
        self.gid = rz.entity_gid(token_key)
        self.sequence = 0
        self.pub = session.declare_publisher(
            data_key,
            encoding=zenoh.Encoding(rz.ENCODING),
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self.token = session.liveliness().declare_token(token_key)

    def put(self, payload: bytes) -> None:
        # The attachment's source timestamp is wall-clock ns since the epoch, as the
        # specification says; simulation time is in the messages' stamps (and /clock).
        self.sequence += 1
        self.pub.put(payload, attachment=rz.attachment(self.sequence, self.gid))


def run(settings: Ros2Settings, bus_settings: BusSettings) -> int:
    topics = settings.topics()
    d, ns, node = settings.domain_id, settings.namespace, settings.node
    qos = keys.ros2_qos(depth=settings.depth)
    drops = bus.DropCounter(log)
    bridge = Bridge()
    lock = threading.Lock()  # the bridge's latest posture is shared by the two loops
    js_hash = rm.type_hash(rm.JOINT_STATE)
    with bus.shutdown_on_signals() as stop, bus.open_session_or_fail(bus_settings) as session:
        zid = str(session.info.zid())
        liveliness = session.liveliness()
        node_token = liveliness.declare_token(keys.ros2_node_token(d, zid, 0, ns, node))

        def endpoint(eid: int, kind: str, topic: str, type_name: str) -> tuple[str, str]:
            h = rm.type_hash(type_name)
            token = keys.ros2_entity_token(d, zid, 0, eid, kind, ns, node, topic, type_name, h, qos)
            return token, keys.ros2_topic(d, topic, type_name, h)

        publishers = {
            name: Ros2Publisher(session, *endpoint(eid, "MP", topics[name], rm.JOINT_STATE))
            for eid, name in ((1, "joint_states"), (2, "cap"))
        }
        if settings.clock:
            publishers["clock"] = Ros2Publisher(session, *endpoint(5, "MP", "/clock", rm.CLOCK))
        target = bus.hot_publisher(session, keys.hand_target(settings.hand))
        # the bridge takes the hand while ROS commands arrive (docs/physics.md, the lease)
        lease = LeaseKeeper(PhysicsClient(session, settings.hand, timeout_s=2.0), "ros2")
        every = settings.publish_every
        count = {"states": 0, "commands": 0}

        def on_state(sample: zenoh.Sample) -> None:
            state = bus.decode_sample(sample, HandState.decode, drops)
            if state is None:
                return
            try:
                with lock:
                    hand, cap = bridge.state_payloads(state)
            except CommandError as exc:
                drops.drop(str(sample.key_expr), str(exc))
                return
            count["states"] += 1
            if count["states"] % every:
                return
            if "clock" in publishers:
                publishers["clock"].put(bridge.clock_payload(state))
            publishers["joint_states"].put(hand)
            if cap is not None:
                publishers["cap"].put(cap)

        def on_command(type_name: str):
            def handle(sample: zenoh.Sample) -> None:
                where = f"{sample.key_expr} ({type_name})"

                def decode(payload: bytes):
                    with lock:
                        return bridge.command(type_name, payload)

                q = bus.decode_sample(sample, decode, drops, where=where)
                if q is None:
                    return
                lease.want()
                target.put(encode_joints(q), attachment=lease.attachment)
                count["commands"] += 1
                if count["commands"] == 1:
                    log.info("first command forwarded from %s", where)

            return handle

        state_sub = session.declare_subscriber(
            keys.hand_state(settings.hand), zenoh.handlers.RingChannel(8)
        )
        loops = [bus.receive_loop(state_sub, on_state, "ros2-states")]
        tokens = [node_token]
        for eid, name, type_name in (
            (3, "command", rm.FLOAT64_MULTI_ARRAY),
            (4, "trajectory", rm.JOINT_TRAJECTORY),
        ):
            token_key, data_key = endpoint(eid, "MS", topics[name], type_name)
            sub = session.declare_subscriber(data_key, zenoh.handlers.FifoChannel(64))
            loops.append(bus.receive_loop(sub, on_command(type_name), f"ros2-{name}"))
            tokens.append(liveliness.declare_token(token_key))
        alive = bus.declare_alive(session, "ros2", bus_settings.instance)
        log.info(
            "ros2 bridge: node %s%s domain %d, publishing %s, %s; commands on %s, %s (%s)",
            ns.rstrip("/") + "/",
            node,
            d,
            topics["joint_states"],
            topics["cap"],
            topics["command"],
            topics["trajectory"],
            js_hash,
        )
        print(
            f"ros2 bridge ready {keys.ros2_topic(d, topics['joint_states'], rm.JOINT_STATE, js_hash)}",
            flush=True,
        )
        stop.wait()
        lease.close()  # gives the hand back while the session is open
        alive.undeclare()
        for t in tokens + [p.token for p in publishers.values()]:
            t.undeclare()
    for loop in loops:
        loop.join(timeout=2)
    log.info(
        "ros2 bridge stopped: %d states, %d commands forwarded, %d dropped",
        count["states"],
        count["commands"],
        drops.total,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    parser = argparse.ArgumentParser(
        prog="python -m services.ros2",
        description="the hand as a ROS 2 node on rmw_zenoh (MM_ROS2_*, MM_BUS_*)",
    )
    parser.parse_args(argv)
    return run(load_or_fail(Ros2Settings), load_or_fail(BusSettings))


if __name__ == "__main__":
    sys.exit(main())
