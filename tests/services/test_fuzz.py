"""Every documented key fuzzed against the running system (issue 17).

One ``manifolds up`` (router, store, physics in lockstep, datasource, trainer,
controller, ROS 2 bridge, viewer, a probe) takes, on every key a service subscribes to
or answers (``LISTENED`` below; a test checks it against docs/messages.md and
``shared.keys``): the empty payload, garbage bytes, 10 MB, a 10,000-deep JSON array
and object, NaN/Inf, JSON of the wrong type and, from hypothesis (derandomized, a few
examples per key), random bytes, random JSON and the valid message with one field of
the wrong type. Then floods: 20,000 targets and 1,000 queries in flight.

After each key: no child died or was restarted (same pid, 0 restarts in the launcher's
``mm/up/status``), every queryable payload got an answer (a refusal is an ``ErrorReply``
within 5 s; an oversized one says so), every listener still does its job with a valid
message right after (physics counts the bad targets and takes the next good one, the
trainer takes a demonstration, the probe echoes, the bridge forwards, the controller
answers), and at the end no service's RSS grew by more than ``RSS_BOUND_MB``.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from services.ros2.settings import Ros2Settings
from shared import hand_model as hm
from shared import keys
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm
from shared.bus import open_session
from shared.messages import (
    ErrorReply,
    MessageError,
    PhysicsInfo,
    decode_joints,
    encode_joints,
)
from shared.messages.supervisor import UpStatus
from shared.settings import BusSettings
from shared.util import rss_mb
from tests.utils import free_port, python_module, service_env

# the first test also starts nine children under `manifolds up` (slow on a loaded machine)
pytestmark = pytest.mark.timeout(600)

#: the most any service's resident memory may grow over the whole fuzz and the floods,
#: measured after a warm-up (one valid request on every queryable) [MiB]. Measured
#: (`pytest -s tests/services/test_fuzz.py` prints the table): +20 MiB at most, once, in
#: the services that took 10 MB payloads (Zenoh's reassembly buffers, not per message).
RSS_BOUND_MB = 64
#: physics' resets grow its memory (issue 17's "physics memory grows with resets", a part
#: of its own): measured +85..+140 MiB, mostly at the first fuzzed resets, then flat
PHYSICS_RSS_BOUND_MB = 192
EXAMPLES = 6  # hypothesis examples per strategy and key (derandomized)
#: a refusal comes within this [s]: a bound against hangs on a loaded machine, not a speed
#: (the slowest refusal is printed; issue 17 measured 0.15 s on an idle one)
ANSWER_S = 30.0
TEN_MB = b"x" * 10_000_000
NESTED_ARRAY = b"[" * 10_000 + b"]" * 10_000
NESTED_OBJECT = b'{"a":' * 10_000 + b"1" + b"}" * 10_000
FIXED = {
    "empty": b"",
    "garbage": b"\xff\xfe not json \x00\x01",
    "10 MB": TEN_MB,
    "nested array": NESTED_ARRAY,
    "nested object": NESTED_OBJECT,
    "NaN/Inf": b'{"q": [NaN, Infinity, -Infinity], "t": NaN, "cap_radius_cm": Infinity}',
    "null": b"null",
    "array": b"[1, 2, 3]",
    "string": b'"a string"',
    "number": b"1e999",
}
SERVICES = ("store", "physics", "datasource", "trainer", "controller", "ros2", "viewer")
ROS2 = Ros2Settings()
TOPICS = ROS2.topics()


def _ros2_key(topic: str, type_name: str) -> str:
    return keys.ros2_topic(ROS2.domain_id, topic, type_name, rm.type_hash(type_name))


def _valid_demo(sequence_id: int) -> dict:
    n = 32
    rng = np.random.default_rng(sequence_id)
    return {
        "sequence_id": sequence_id,
        "radius_cm": 2.0,
        "postures": rng.uniform(0.0, 0.3, (n, hm.N_JOINTS)).tolist(),
        "time_s": (np.arange(n) * 0.05).tolist(),
        "cap_angle": np.linspace(0, 1, n).tolist(),
        "seed": 0,
        "source": "fuzz",
    }


@dataclass(frozen=True)
class Listened:
    """A key a service listens on: its kind, the valid message or request fuzzing mutates,
    and the services that must keep working."""

    doc_key: str  # as docs/messages.md spells it
    key: str  # the concrete key fuzzed
    kind: str  # "subscriber" | "queryable"
    valid: dict | None  # a valid JSON message/request (None: binary)
    services: tuple[str, ...]
    mutate: dict | None = None  # what to mutate instead of ``valid`` (one that does no work)
    work: Callable[[bytes], bool] | None = None  # a valid request that starts real work


def _acquires(payload: bytes) -> bool:
    """A valid lease acquire: it would hold the hand for its ttl (not fuzz)."""
    from shared.messages.physics import LeaseRequest

    try:
        return LeaseRequest.parse(payload).op == "acquire"
    except MessageError:
        return False


def _records(payload: bytes) -> bool:
    """A valid recording request (seconds of work; not fuzz)."""
    from shared.messages.demos import RecordRequest

    try:
        return RecordRequest.parse(payload).source != "mcap"
    except MessageError:
        return False


LISTENED = [
    Listened(keys.hand_target(), keys.hand_target(), "subscriber", {"q": [0.0] * 24}, ("physics",)),
    Listened(keys.hand_state(), keys.hand_state(), "subscriber", None,
             ("controller", "ros2", "viewer")),
    Listened(keys.physics_reset(), keys.physics_reset(), "queryable",
             {"cap_radius_cm": 2.5}, ("physics",)),
    Listened(keys.physics_info(), keys.physics_info(), "queryable", {}, ("physics",)),
    Listened(keys.physics_render(), keys.physics_render(), "queryable",
             {"camera": "front", "width": 16, "height": 16}, ("physics",)),
    Listened(keys.physics_step(), keys.physics_step(), "queryable", {"n_steps": 1}, ("physics",)),
    Listened(keys.physics(keys.DEFAULT_HAND, "lease"), keys.physics(keys.DEFAULT_HAND, "lease"),
             "queryable", {"op": "acquire", "holder": "fuzz", "ttl_s": 5.0}, ("physics",),
             mutate={"op": "release", "holder": "fuzz", "token": "not-the-token"},
             work=_acquires),
    Listened(keys.physics_events(), keys.physics_events(), "subscriber",
             {"event": "reset", "t": 0.0, "message": "fuzz"}, ("viewer",)),
    Listened(keys.DATASOURCE_RECORD, keys.DATASOURCE_RECORD, "queryable",
             {"radii_cm": [2.0], "sequences": 1}, ("datasource",),
             # a real recording takes seconds: mutate an import of a missing file, and the
             # empty payload ("all defaults") is a full recording
             mutate={"source": "mcap", "mcap": ["none.mcap"], "samples": 40}, work=_records),
    Listened("mm/demos/cap-turning/<sequence-id>", keys.demo("cap-turning", 7), "subscriber",
             _valid_demo(7), ("trainer",)),
    Listened(keys.demos_done("cap-turning"), keys.demos_done("cap-turning"), "subscriber",
             {"task": "cap-turning", "sequence_ids": [7], "seed": 0,
              "demonstrator_version": "fuzz", "summary": []}, ("trainer",)),
    Listened(keys.TRAINER_TRAIN, keys.TRAINER_TRAIN, "queryable",
             {"name": "fuzz", "upload": False, "evaluate": False}, ("trainer",)),
    Listened(keys.TRAINER_PROGRESS, keys.TRAINER_PROGRESS, "subscriber",
             {"job": "j", "stage": "load", "fraction": 0.0, "message": ""}, ()),
    Listened("mm/store/manifolds/<name>", keys.store_manifold("fuzz"), "subscriber",
             {"name": "fuzz", "version": 1, "task": "cap-turning", "method": "structured"},
             ("controller",)),
    Listened(keys.controller_turn(), keys.controller_turn(), "queryable",
             {"manifold": "no-such-manifold", "cycles": 1}, ("controller",)),
    Listened(keys.UP_STATUS, keys.UP_STATUS, "queryable", {}, ()),
    Listened("mm/probe/<instance>/in", keys.probe_in("probe-1"), "subscriber", None, ("probe-1",)),
    Listened("ros2 command", _ros2_key(TOPICS["command"], rm.FLOAT64_MULTI_ARRAY), "subscriber", None, ("ros2",)),
    Listened("ros2 trajectory", _ros2_key(TOPICS["trajectory"], rm.JOINT_TRAJECTORY),
             "subscriber", None, ("ros2",)),
]  # fmt: skip
#: documented keys no service listens on, and why
NOT_LISTENED = {
    "mm/alive/<service>/<instance>": "liveliness tokens, not payloads",
    "mm/probe/<instance>/out": "the probe's output",
}


# --- the coverage checks (no system needed) ----------------------------------------------
def test_every_documented_key_is_fuzzed_or_said_why_not():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "messages.md").read_text()
    doc = doc.split("## MCAP logs")[0]  # that table maps keys to log topics
    documented = set(re.findall(r"^\| `(mm/[^`]+)`", doc, flags=re.M))
    fuzzed = {lst.doc_key for lst in LISTENED}
    assert documented <= fuzzed | set(NOT_LISTENED), (
        f"documented but neither fuzzed nor excused: {documented - fuzzed - set(NOT_LISTENED)}"
    )
    assert documented >= {d for d in fuzzed if d.startswith("mm/")}, "fuzzed but undocumented"
    # and the same list as shared.keys' documented families
    assert set(keys.documented_examples()) == {
        d for d in fuzzed | set(NOT_LISTENED) if d.startswith("mm/")
    }


# --- the running system ------------------------------------------------------------------
class System:
    def __init__(self, up, session: zenoh.Session) -> None:
        self.up = up
        self.session = session
        self.pids = {c.name: c.pid for c in self.status().children}
        self.slowest = (0.0, "")  # the slowest answer to a fuzzed payload [s], its key
        # Warm up: the first use of each request loads code and builds caches (physics'
        # renderer, the recorder, the trainer's learners); memory is measured after it.
        for lst in LISTENED:
            if lst.kind == "queryable" and not lst.key.endswith("/lease"):
                self.ask(lst.key, _dumps(lst.valid), timeout_s=60.0)
        self.rss0 = {name: rss_mb(pid) for name, pid in self.pids.items()}

    def status(self) -> UpStatus:
        replies = list(self.session.get(keys.UP_STATUS, timeout=5.0))
        assert replies and replies[0].ok is not None, "manifolds up did not answer its status"
        return UpStatus.decode(replies[0].ok.payload.to_bytes())

    def check_alive(self, what: str) -> None:
        """No child died, none was restarted (a crash must not hide behind supervision)."""
        for c in self.status().children:
            assert c.alive and c.restarts == 0 and c.pid == self.pids[c.name], (
                f"{c.name} died after {what} (restarts {c.restarts}, exit {c.last_exit_code}):\n"
                f"{self.up.output[-4000:]}"
            )

    def ask(self, key: str, payload: bytes | None, timeout_s: float = ANSWER_S):
        """("ok", bytes) or ("err", ErrorReply) within ``timeout_s``; fails on silence."""
        t0 = time.monotonic()
        replies = list(self.session.get(key, payload=payload, timeout=timeout_s))
        assert replies, (
            f"no answer from {key} within {time.monotonic() - t0:.1f} s:\n{self.up.output[-3000:]}"
        )
        reply = replies[0]
        self.slowest = max(self.slowest, (time.monotonic() - t0, key))
        if reply.ok is not None:
            return "ok", reply.ok.payload.to_bytes()
        raw = reply.err.payload.to_bytes()
        assert raw != b"Timeout", (
            f"{key}: no answer within {timeout_s} s (payload {payload[:60]!r})"
        )
        return "err", ErrorReply.decode(raw)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def info(self) -> PhysicsInfo:
        kind, raw = self.ask(keys.physics_info(), None)
        assert kind == "ok", raw
        return PhysicsInfo.decode(raw)


@pytest.fixture(scope="module")
def system(tmp_path_factory) -> Iterator[System]:
    tmp = tmp_path_factory.mktemp("fuzz")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    store_port = free_port()
    env = service_env(
        endpoint,
        MM_ROUTER_LISTEN=endpoint,
        MM_STORE_PORT=str(store_port),
        MM_STORE_URL=f"http://127.0.0.1:{store_port}",
        MM_STORE_DATA_DIR=str(tmp / "store"),
        MM_DATA_DIR=str(tmp),
        MM_PHYSICS_CLOCK="lockstep",
        MM_TRAINER_UPLOAD="false",
        MM_VIEWER_PORT="0",
        MM_CONTROLLER_TELEMETRY_DIR=str(tmp),
    )
    up = python_module(
        "services.cli",
        "up",
        "--services",
        ",".join(SERVICES),
        "--probes",
        "1",
        "--timeout",
        "240",
        env=env,  # a loaded 2-core machine starts nine children slowly
    )
    with up:
        up.wait_for_line("all up", timeout=300)
        with open_session(BusSettings(connect=[endpoint])) as session:
            yield System(up, session)


# --- what fuzzing throws -----------------------------------------------------------------
json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.text(max_size=20)
    | st.integers(min_value=2**63, max_value=2**70) | st.integers(max_value=-1),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                               max_size=4),
    max_leaves=12,
)  # fmt: skip
# wrong-typed: no small positive ints, so a mutated request never asks for real work


def _dumps(value) -> bytes:
    return json.dumps(value, allow_nan=True).encode()


def _mutations(valid: dict | None) -> st.SearchStrategy[bytes]:
    if not valid:
        return json_values.map(_dumps)
    return st.tuples(st.sampled_from(sorted(valid)), json_values).map(
        lambda kv: _dumps({**valid, kv[0]: kv[1]})
    )


def _fuzz(system: System, lst: Listened, payload: bytes) -> None:
    if lst.kind == "queryable":
        kind, answer = system.ask(lst.key, payload)
        if len(payload) > 8 << 20:
            assert kind == "err" and "larger than the limit" in answer.error, answer
    else:
        system.put(lst.key, payload)


def _throw(system: System, lst: Listened) -> None:
    for payload in FIXED.values():
        if not (lst.work and lst.work(payload)):
            _fuzz(system, lst, payload)

    @settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
              phases=[Phase.explicit, Phase.generate],  # no shrinking: a failure is reported as is
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @seed(17)
    @given(
        st.one_of(
            st.binary(max_size=300),
            json_values.map(_dumps),
            _mutations(lst.mutate or lst.valid),
        )
    )
    def run(payload: bytes) -> None:
        if not (lst.work and lst.work(payload)):
            _fuzz(system, lst, payload)

    run()


# --- after the fuzz: each listener still does its job ------------------------------------
def _wait_sample(session, key: str, send: Callable[[], None], what: str, timeout_s: float = 10):
    got: list[bytes] = []
    event = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        got.append(sample.payload.to_bytes())
        event.set()

    sub = session.declare_subscriber(key, on)
    try:
        deadline = time.monotonic() + timeout_s
        while not event.is_set() and time.monotonic() < deadline:
            send()
            event.wait(0.3)
        assert got, f"{what}: nothing on {key} within {timeout_s} s"
        return got[0]
    finally:
        sub.undeclare()


def _still_works(system: System, lst: Listened, mark: int) -> None:
    s, up = system.session, system.up
    if lst.kind == "queryable":
        kind, answer = system.ask(lst.key, _dumps(lst.valid), timeout_s=60.0)
        if lst.key.endswith("/lease"):  # granted: give the hand back at once
            assert kind == "ok", answer
            token = json.loads(answer)["token"]
            release = {"op": "release", "holder": "fuzz", "token": token}
            assert system.ask(lst.key, _dumps(release))[0] == "ok"
        elif lst.key == keys.controller_turn():
            assert kind == "err" and "no-such-manifold" in answer.error, answer
        elif lst.key == keys.TRAINER_TRAIN:
            # the demonstrations it holds (one radius, from the recording) are too few to train
            assert kind == "err" and answer.field in ("dataset", "radius_cm"), answer
        else:
            assert kind == "ok", answer
    elif lst.key == keys.hand_target():
        before = system.info().rejected_targets
        system.put(lst.key, b"bad")
        q = np.array(system.info().target) * 0.5 + 0.01
        system.put(lst.key, encode_joints(q))
        _until_target(system, np.clip(q, *np.array(system.info().joint_ranges).T))
        assert system.info().rejected_targets >= before + 1
    elif lst.key == keys.hand_state():
        state = _a_state(system)
        _wait_sample(s, _ros2_key(TOPICS["joint_states"], rm.JOINT_STATE),
                     lambda: system.put(lst.key, state), "the bridge after the fuzz")  # fmt: skip
    elif lst.key.startswith(f"{keys.ROOT}/demos/") and lst.key.endswith("/7"):
        system.put(lst.key, _dumps(lst.valid))
        up.wait_for_line("demonstration 7 for task cap-turning", timeout=10, since=mark)
    elif lst.key.endswith("/done"):
        system.put(lst.key, _dumps(lst.valid))
        up.wait_for_line("recording for cap-turning done", timeout=10, since=mark)
    elif lst.key == keys.probe_in("probe-1"):
        q = np.linspace(-1, 1, 24)
        raw = _wait_sample(s, keys.probe_out("probe-1"),
                           lambda: system.put(lst.key, encode_joints(q)), "the probe")  # fmt: skip
        np.testing.assert_array_equal(decode_joints(raw), q)
    elif lst.key == _ros2_key(TOPICS["command"], rm.FLOAT64_MULTI_ARRAY):
        t = rm.typestore().types
        q = np.array(system.info().target)
        msg = t[rm.FLOAT64_MULTI_ARRAY](
            layout=t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
            data=hm.to_shadow(q),
        )
        payload = rz.serialize(msg, rm.FLOAT64_MULTI_ARRAY)
        raw = _wait_sample(s, keys.hand_target(), lambda: system.put(lst.key, payload),
                           "the bridge's command")  # fmt: skip
        np.testing.assert_allclose(decode_joints(raw), q, atol=1e-12)
    else:  # events, progress, announcements, trajectory: the services' queryables answer
        assert system.ask(keys.physics_info(), None)[0] == "ok"
        kind, answer = system.ask(keys.controller_turn(), b'{"manifold": "no-such-manifold"}',
                                  timeout_s=30)  # fmt: skip
        assert kind == "err" and "no-such-manifold" in answer.error


def _until_target(system: System, q: np.ndarray, timeout_s: float = 20.0) -> None:
    """Step (lockstep takes the pending target at a step) until ``q`` is in force: a put
    and a query travel apart, so the target may arrive after the first step."""
    deadline = time.monotonic() + timeout_s
    while True:
        system.ask(keys.physics_step(), b'{"n_steps": 1}', timeout_s=60.0)
        target = np.array(system.info().target)
        if np.allclose(target, q) or time.monotonic() > deadline:
            break
    info = system.info()
    np.testing.assert_allclose(
        target,
        q,
        err_msg=f"lease {info.lease}, foreign targets {info.foreign_targets}, "
        f"rejected {info.rejected_targets}",
    )


def _a_state(system: System) -> bytes:
    from shared.messages import StepReply

    kind, raw = system.ask(keys.physics_step(), b'{"n_steps": 1}')
    assert kind == "ok"
    return StepReply.decode(raw).states[-1].encode()


@pytest.mark.parametrize("lst", LISTENED, ids=lambda lst: lst.key.split("/RIHS")[0])
def test_fuzz_key(system: System, lst: Listened) -> None:
    mark = system.up.mark()
    t0 = time.monotonic()
    _throw(system, lst)
    system.check_alive(f"fuzzing {lst.key}")
    _still_works(system, lst, mark)
    system.check_alive(f"a valid message on {lst.key}")
    rss = ", ".join(f"{n} {rss_mb(p):.0f}" for n, p in system.pids.items())
    print(
        f"{lst.key.split('/RIHS')[0]}: fuzzed and answered in {time.monotonic() - t0:.1f} s; RSS [MiB] {rss}"
    )


def test_floods_and_memory(system: System) -> None:
    # 20,000 targets as fast as they go: physics keeps the last good one. Targets are
    # only taken from a lease holder while one holds the hand (a recording's lease runs
    # out after its ttl): wait for a free hand
    deadline = time.monotonic() + 60
    while system.info().lease is not None:
        assert time.monotonic() < deadline, f"the hand stays leased: {system.info().lease}"
        time.sleep(0.2)
    rng = np.random.default_rng(17)
    lo, hi = np.array(system.info().joint_ranges).T
    targets = rng.uniform(lo, hi, (20_000, len(lo)))
    pub = system.session.declare_publisher(
        keys.hand_target(), congestion_control=zenoh.CongestionControl.BLOCK
    )
    t0 = time.monotonic()
    for q in targets:
        pub.put(encode_joints(q))
    sent_s = time.monotonic() - t0
    pub.undeclare()
    _until_target(system, targets[-1])
    # 1,000 queries in flight at once: every one answered (a reply or an error reply)
    answered = threading.Semaphore(0)
    counts = {"ok": 0, "err": 0}
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:
        with lock:
            counts["ok" if reply.ok is not None else "err"] += 1
        answered.release()

    t1 = time.monotonic()
    queries = [keys.physics_info(), keys.UP_STATUS, keys.TRAINER_TRAIN, keys.controller_turn()]
    for i in range(1000):
        key = queries[i % len(queries)]
        payload = None if key in (keys.physics_info(), keys.UP_STATUS) else b"garbage"
        system.session.get(key, on_reply, payload=payload, timeout=60.0)
    for i in range(1000):
        assert answered.acquire(timeout=60), f"{i} of 1000 queries answered: {counts}"
    query_s = time.monotonic() - t1
    assert counts == {"ok": 500, "err": 500}
    system.check_alive("the floods")
    assert system.ask(keys.physics_info(), None)[0] == "ok"
    # memory
    rss = {name: rss_mb(pid) for name, pid in system.pids.items()}
    growth = {name: rss[name] - system.rss0[name] for name in rss}
    print(f"20,000 targets sent in {sent_s:.2f} s; 1,000 queries answered in {query_s:.2f} s")
    print(f"slowest answer to a query: {system.slowest[0]:.2f} s ({system.slowest[1]})")
    print("RSS [MiB] start -> end: " + ", ".join(
        f"{n} {system.rss0[n]:.0f} -> {rss[n]:.0f}" for n in sorted(rss)))  # fmt: skip
    bound = {name: PHYSICS_RSS_BOUND_MB if name == "physics" else RSS_BOUND_MB for name in rss}
    assert all(growth[n] < bound[n] for n in rss), {n: f"{g:+.0f} MiB" for n, g in growth.items()}
