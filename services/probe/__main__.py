"""A trivial but real bus participant, used to check the wiring end to end.

It declares ``mm/alive/probe/<instance>``, and echoes every joint vector it
receives on ``mm/probe/<instance>/in`` to ``mm/probe/<instance>/out`` after
decoding and re-encoding it with the hot-path codec. Bad payloads are counted
and dropped.

    python -m services.probe --instance a
"""

from __future__ import annotations

import argparse
import logging
import sys

import zenoh

from shared import keys
from shared.bus import (
    DropCounter,
    declare_alive,
    decode_sample,
    hot_publisher,
    open_session_or_fail,
    receive_loop,
    shutdown_on_signals,
)
from shared.messages import decode_joints, encode_joints
from shared.settings import BusSettings, load_or_fail

log = logging.getLogger("mm.probe")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    parser = argparse.ArgumentParser(prog="python -m services.probe", description=__doc__)
    parser.add_argument("--instance", default=None, help="instance id (default MM_BUS_INSTANCE)")
    args = parser.parse_args(argv)
    bus = load_or_fail(BusSettings, **({"instance": args.instance} if args.instance else {}))
    drops = DropCounter(log)
    with shutdown_on_signals() as stop:
        with open_session_or_fail(bus) as session:
            out = hot_publisher(session, keys.probe_out(bus.instance))
            sub = session.declare_subscriber(
                keys.probe_in(bus.instance), zenoh.handlers.FifoChannel(256)
            )

            def echo(sample: zenoh.Sample) -> None:
                q = decode_sample(sample, decode_joints, drops)
                if q is not None:
                    out.put(encode_joints(q))

            receiver = receive_loop(sub, echo, "probe-echo")
            token = declare_alive(session, "probe", bus.instance)
            log.info("probe %s alive", bus.instance)
            stop.wait()
            token.undeclare()
        receiver.join(timeout=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
