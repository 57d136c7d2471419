"""Codecs, keys and settings: the single sources of truth."""

from __future__ import annotations

import re

import numpy as np
import pytest

from shared import keys
from shared.hand_model import JOINT_NAMES, N_JOINTS, clamp_to_ranges, joint_index
from shared.messages import (
    JOINT_VECTOR_BYTES,
    HandState,
    JointTarget,
    MessageError,
    decode_joints,
    decode_joints_any,
    encode_joints,
)
from shared.settings import BusSettings, RouterSettings, SettingsError, load
from tests.utils import REPO

DOCS = REPO / "docs" / "messages.md"


def test_joint_vector_roundtrip_is_bit_exact_little_endian():
    q = np.random.default_rng(0).normal(size=N_JOINTS)
    payload = encode_joints(q)
    assert len(payload) == JOINT_VECTOR_BYTES == 192
    assert payload == q.astype("<f8").tobytes()
    np.testing.assert_array_equal(decode_joints(payload), q)


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\x00" * 191,
        b"\x00" * 200,
        np.full(24, np.nan).tobytes(),
        np.full(24, np.inf).tobytes(),
    ],
)
def test_bad_joint_vectors_are_rejected(payload):
    with pytest.raises(MessageError):
        decode_joints(payload)


def test_encode_rejects_wrong_shape_and_nan():
    with pytest.raises(MessageError, match="shape"):
        encode_joints(np.zeros(23))
    with pytest.raises(MessageError, match="NaN"):
        encode_joints(np.full(24, np.nan))


def test_json_joint_target_accepted_and_validated():
    q = decode_joints_any(JointTarget(q=[0.1] * 24).encode())
    np.testing.assert_allclose(q, 0.1)
    for bad in (b'{"q": [1, 2]}', b'{"q": "x"}', b'"just a string"', b"{nonsense", b'{"q": [NaN]}'):
        with pytest.raises(MessageError):
            decode_joints_any(bad)


def test_hand_state_strict():
    contacts = {t: {"touching": False, "force": 0.0} for t in ("ff", "mf", "rf", "lf", "th")}
    state = HandState(t=0.1, q=[0.0] * 24, cap_angle=0.0, cap_velocity=0.0, contacts=contacts)
    assert HandState.decode(state.encode()) == state
    with pytest.raises(MessageError, match="q"):
        HandState.decode(state.encode().replace(b'"q":[0.0,', b'"q":["0.0",'))
    with pytest.raises(MessageError, match="Extra inputs"):
        HandState.decode(state.encode()[:-1] + b',"extra":1}')


def test_joint_model_helpers():
    assert len(JOINT_NAMES) == 24 and JOINT_NAMES[0] == "WRJ1" and JOINT_NAMES[-1] == "THJ0"
    assert joint_index("robot0:FFJ3") == 2
    with pytest.raises(ValueError, match="valid joints"):
        joint_index("XXJ9")
    clamped = clamp_to_ranges(np.full(24, 10.0))
    assert clamped.max() <= 1.571


def test_keys_reject_structure_changing_chunks():
    assert keys.hand_target("rh") == "mm/hand/rh/target"
    assert keys.parse_alive(keys.alive("physics", "main")) == ("physics", "main")
    for bad in ("a/b", "*", "**", "$x", ""):
        with pytest.raises(ValueError):
            keys.hand_state(bad)


def test_every_key_family_is_documented():
    text = DOCS.read_text()
    documented = set(re.findall(r"`(mm/[^`]+)`", text))
    for key in keys.documented_examples():
        assert key in documented, f"{key} missing from docs/messages.md"


def test_settings_from_env(monkeypatch):
    monkeypatch.setenv("MM_BUS_CONNECT", "tcp/127.0.0.1:1, tcp/127.0.0.1:2")
    monkeypatch.setenv("MM_ROUTER_LISTEN", "tcp/127.0.0.1:3")
    assert load(BusSettings).connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert load(RouterSettings).listen == ["tcp/127.0.0.1:3"]
    monkeypatch.setenv("MM_BUS_LEASE_MS", "10")
    with pytest.raises(SettingsError, match="MM_BUS_LEASE_MS"):
        load(BusSettings)
