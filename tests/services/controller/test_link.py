"""The controller's Zenoh link: states in order, a backlog skipped to the newest."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from services.controller.__main__ import ZenohHandLink
from services.controller.local import LocalHandLink
from services.controller.settings import ControllerSettings
from shared import keys
from shared.bus import DropCounter, Latest


def _states(n: int):
    link = LocalHandLink(2.5)
    return [link.next_state(0) for _ in range(n)]


def test_a_backlog_is_skipped_to_the_newest_state(bus_session):
    settings = ControllerSettings()
    link = ZenohHandLink(bus_session, settings, DropCounter(logging.getLogger("test")))
    pub = bus_session.declare_publisher(keys.hand_state(settings.hand))
    states = _states(6)
    link.start_turn()
    for s in states:
        pub.put(s.encode())
    assert link._states.wait_received(len(states), timeout_s=5.0)
    newest = link.next_state(timeout_s=1.0)
    assert newest is not None and newest.t == pytest.approx(states[-1].t)
    assert link.skipped == len(states) - 1
    assert link.next_state(timeout_s=0.05) is None  # nothing left
    # one at a time: nothing skipped
    link.start_turn()
    pub.put(states[0].encode())
    assert link._states.wait_received(len(states) + 1, timeout_s=5.0)
    assert link.next_state(timeout_s=2.0).t == pytest.approx(states[0].t)
    assert link.skipped == 0
    pub.undeclare()


def test_a_bad_state_is_counted_and_skipped(bus_session):
    settings = ControllerSettings()
    drops = DropCounter(logging.getLogger("test"))
    link = ZenohHandLink(bus_session, settings, drops)
    pub = bus_session.declare_publisher(keys.hand_state(settings.hand))
    link.start_turn()
    pub.put(b'{"t": "not a state"}')
    assert link.next_state(timeout_s=1.0) is None
    assert drops.total == 1
    pub.undeclare()


def test_an_idle_link_keeps_no_states(bus_session):
    """Between turns states are not queued (issue 17: an idle controller logged a drop
    for every state it could not queue); the ones of a turn are, and after it none."""
    settings = ControllerSettings()
    link = ZenohHandLink(bus_session, settings, DropCounter(logging.getLogger("test")))
    pub = bus_session.declare_publisher(keys.hand_state(settings.hand))
    state = _states(1)[0]
    # a turn's first state shows that the link's subscriber is connected
    link.start_turn()
    pub.put(state.encode())
    assert link.next_state(timeout_s=5.0) is not None
    link.end_turn()
    seen = Latest()  # a second subscriber of the same session: the idle states did arrive
    watch = bus_session.declare_subscriber(keys.hand_state(settings.hand), seen.put)
    for _ in range(50):
        pub.put(state.encode())
    assert seen.wait_received(50, timeout_s=5.0)
    watch.undeclare()
    # checked before the next turn: the link's own callbacks for the idle states may lag
    # the watcher's (a CI run counted 8 of them once start_turn had been called)
    assert link._states.received == 1  # the 50 idle states were never kept
    link.start_turn()
    pub.put(state.encode())
    assert link.next_state(timeout_s=5.0) is not None
    pub.undeclare()


def test_local_link_delays_commands():
    link = LocalHandLink(2.5, delay_states=3)
    link.next_state(0)
    start = link.sim.target.copy()
    q = start + 0.05
    link.send(q)
    for _ in range(3):  # three state periods still run on the old target
        link.next_state(0)
        np.testing.assert_array_equal(link.sim.target, start)
    link.next_state(0)
    assert not np.array_equal(link.sim.target, start)
