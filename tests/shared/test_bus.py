"""The one decoding path of shared.bus: sizes before parsing, depth, counted drops, and
what an unanswered query says."""

from __future__ import annotations

import logging
import time

import pytest
import zenoh

from shared import bus
from shared.messages import HandState, MessageError, RequestError, StepRequest
from shared.messages.core import MAX_MESSAGE_BYTES
from shared.messages.demos import DemosDone
from shared.messages.trainer import DemonstrationMessage, TrainRequest

NESTED = b"[" * 10_000 + b"]" * 10_000


class Sample:
    """What a subscriber callback gets, as far as decode_sample reads it."""

    def __init__(self, payload: bytes, key: str = "mm/demos/cap-turning/done") -> None:
        self.payload = zenoh.ZBytes(payload)
        self.key_expr = key


@pytest.mark.parametrize("decode", [DemosDone.decode, DemonstrationMessage.decode,
                                    HandState.decode, TrainRequest.parse])  # fmt: skip
def test_deep_nesting_is_refused_by_the_parser(decode):
    # issue 17: this payload on mm/demos/cap-turning/done ended the trainer (RecursionError)
    with pytest.raises(RequestError if decode == TrainRequest.parse else MessageError,
                       match="recursion limit"):  # fmt: skip
        decode(NESTED)


def test_oversized_payloads_are_refused_by_size_before_parsing():
    drops = bus.DropCounter(logging.getLogger("test"))
    calls = []

    def decode(payload: bytes):
        calls.append(len(payload))
        return DemosDone.decode(payload)

    assert bus.decode_sample(Sample(b"x" * (MAX_MESSAGE_BYTES + 1)), decode, drops) is None
    assert calls == [] and drops.counts["mm/demos/cap-turning/done"] == 1
    with pytest.raises(RequestError, match="larger than the limit of 8388608 bytes"):
        StepRequest.parse(b" " * 10_000_000)
    with pytest.raises(MessageError, match="larger than the limit"):
        HandState.decode(b"{" * (MAX_MESSAGE_BYTES + 1))


def test_anything_a_decoder_raises_is_a_counted_drop():
    drops = bus.DropCounter(logging.getLogger("test"))

    def boom(_payload: bytes):
        raise RecursionError("deep")

    assert bus.decode_sample(Sample(b"{}"), boom, drops) is None
    assert bus.decode_sample(Sample(NESTED), DemosDone.decode, drops) is None
    assert drops.total == 2


def test_drops_are_logged_at_a_bounded_rate(caplog):
    drops = bus.DropCounter(logging.getLogger("test.drops"), first=5, interval_s=3600)
    with caplog.at_level(logging.WARNING, logger="test.drops"):
        for _ in range(10_000):
            drops.drop("mm/hand/rh/state", "bad")
    assert drops.total == 10_000
    assert len(caplog.records) == 5  # the first five, then one per interval


def test_an_unanswered_query_says_so_at_once(bus_session):
    t0 = time.monotonic()
    with pytest.raises(bus.BusError, match=r"ended after 0\.\d s without a reply \(of the 30\.0"):
        bus.query(bus_session, "mm/nothing/serves/this", timeout_s=30.0)
    assert time.monotonic() - t0 < 30.0


def test_a_served_queryable_refuses_an_oversized_request_by_size(bus_session):
    seen = []

    def handler(payload: bytes | None) -> bytes:
        seen.append(payload)
        return b"{}"

    bus.serve_key(bus_session, "mm/test/oversized", handler, "application/json", "test")
    with pytest.raises(bus.BusError, match="payload of 2000000 bytes is larger than the limit"):
        bus.query(bus_session, "mm/test/oversized", b"x" * 2_000_000, timeout_s=10)
    assert bus.query(bus_session, "mm/test/oversized", b"{}", timeout_s=10) == b"{}"
    assert seen == [b"{}"]
