"""The live page end to end: router + physics (real time, so the hand moves) + the viewer
(``python -m services.viewer``) + headless Chromium. Screenshots 0.5 and 1 s of
simulation time after a first: the hand is drawn (white hand pixels in the frame) and has moved.

Set ``MM_TEST_LIVE_SCREENSHOTS=<dir>`` to keep the screenshots (docs/demo/live-*.png were
made that way).
"""

from __future__ import annotations

import math
import os
import shutil
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from shared import bus, keys, tasks
from shared.messages import encode_joints
from tests.services.viewer.browser import CHROMIUM, Browser
from tests.utils import free_port, python_module, service_env

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install -y chromium)"),
]
SHOTS = os.environ.get("MM_TEST_LIVE_SCREENSHOTS")


def _env(endpoint: str, **extra: str) -> dict[str, str]:
    return service_env(endpoint, **{"MM_BUS_INSTANCE": "viewer-test", **extra})


@pytest.fixture
def mover(bus_session) -> Iterator[callable]:
    """Stream targets that swing the hand's joints around the middle of their ranges
    (50 Hz); an arm (the door's) stays at zero, so the hand stays in view."""
    stop = threading.Event()
    threads: list[threading.Thread] = []

    def start(task_name: str, hand: str) -> None:
        task = tasks.get(task_name)
        lo, hi = task.joint_ranges[:, 0], task.joint_ranges[:, 1]
        hand_joints = np.zeros(task.posture_dim, dtype=bool)
        hand_joints[task.error_joints] = True
        rest = task.clamp(np.zeros(task.posture_dim))
        publisher = bus.hot_publisher(bus_session, keys.hand_target(hand))

        def loop() -> None:
            t0 = time.monotonic()
            while not stop.is_set():
                phase = 2 * math.pi * (time.monotonic() - t0) / 1.5
                swing = 0.5 * (lo + hi) + 0.3 * (hi - lo) * math.sin(phase)
                q = np.where(hand_joints, swing, rest)
                publisher.put(encode_joints(q, task.posture_dim))
                stop.wait(0.02)

        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        threads.append(thread)

    yield start
    stop.set()
    for thread in threads:
        thread.join(timeout=2)


def _hand_pixels(shot: Path, box: dict) -> np.ndarray:
    """The hand canvas of a screenshot (RGB, int)."""
    image = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int16)
    x, y, w, h = (int(round(box[k])) for k in ("x", "y", "width", "height"))
    return image[y : y + h, x : x + w]


def _hand_coloured(task: str, rgb: np.ndarray) -> np.ndarray:
    """Pixels of the hand's colour: the Shadow hand is white (floor, bottle and cap are
    coloured), the Adroit hand tan (the table is white marble, the door dark wood)."""
    if task == "cap-turning":
        return rgb.min(axis=2) > 170
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r > b + 40) & (r > 110) & (g > 70)


@pytest.mark.parametrize(
    ("task", "hand"), [("cap-turning", "lvc"), ("door-opening", "lvd")], ids=["cap", "door"]
)
def test_the_live_page_shows_the_hand_moving(
    router_endpoint, bus_session, mover, tmp_path, task, hand
):
    physics_env = _env(
        router_endpoint,
        MM_PHYSICS_TASK=task,
        MM_PHYSICS_HAND=hand,
        MM_PHYSICS_CLOCK="realtime",
        MM_PHYSICS_WATCHDOG_S="0",
    )
    port = free_port()
    if task == "cap-turning":  # the service, configured by MM_VIEWER_*
        viewer_proc = python_module(
            "services.viewer",
            env=_env(router_endpoint, MM_VIEWER_HAND=hand, MM_VIEWER_PORT=str(port)),
        )
    else:  # the command: manifolds view
        viewer_proc = python_module(
            "services.cli", "view", "--hand", hand, "--port", str(port), env=_env(router_endpoint)
        )
    with python_module("services.physics", env=physics_env) as physics:
        physics.wait_for_line("physics ready", timeout=60)
        with viewer_proc as viewer, Browser() as browser:
            viewer.wait_for_line("viewer ready", timeout=30)
            mover(task, hand)
            # a payload that is not a state: counted and dropped, the view goes on
            bus_session.put(keys.hand_state(hand), b"not a state")
            browser.open(f"http://127.0.0.1:{port}/live")
            browser.wait_for("window.liveview && window.liveview.frames >= 2", 30, "a frame")
            t1 = browser.evaluate("window.liveview.frameTime")
            box = browser.evaluate(
                "(() => { const r = document.getElementById('hand').getBoundingClientRect();"
                " return {x: r.x, y: r.y, width: r.width, height: r.height}; })()"
            )
            first = browser.screenshot(tmp_path / f"live-{task}-1.png")
            # 0.25-1 s of simulation time later, not a blind sleep: the swing is periodic
            # (1.5 s of wall time), so at one offset some phase gives two poses alike (a CI
            # run: 0.7 % of the pixels changed), and under load simulation time may run behind
            # wall time, so two offsets were not enough either (another: 0.9 % at the best
            # of 0.5 and 1 s); four cover the period
            later = []
            for dt in (0.25, 0.5, 0.75, 1.0):
                browser.wait_for(f"window.liveview.frameTime >= {t1 + dt}", 20, "a newer frame")
                later.append((browser.evaluate("window.liveview.frameTime"),
                              browser.screenshot(tmp_path / f"live-{task}-{dt:g}.png")))  # fmt: skip
            plotted = browser.evaluate("window.liveview.states")
            status = browser.evaluate("document.getElementById('status').textContent")
            assert viewer.alive(), viewer.output[-3000:]
        assert physics.alive(), physics.output[-3000:]

    a = _hand_pixels(first, box)
    assert a.shape[0] > 100 and a.shape[1] > 100, box
    hand_a = _hand_coloured(task, a)
    moves = []
    for t2, shot in later:
        b = _hand_pixels(shot, box)
        moves.append((float((np.abs(a - b).max(axis=2) > 40).mean()), t2, b))
    _, t2, b = max(moves, key=lambda m: m[0])
    hand_b = _hand_coloured(task, b)
    assert hand_a.mean() > 0.01 and hand_b.mean() > 0.01, "no hand drawn"
    changed = np.abs(a - b).max(axis=2) > 40
    assert changed.mean() > 0.01, f"nothing moved between t={t1} and t={t2} s"
    # what moved is the hand: most changed pixels are hand-coloured in one of the shots
    assert ((hand_a | hand_b) & changed).sum() > 0.5 * changed.sum()
    assert later[-1][0] >= t1 + 1.0  # the sum the page was waited on (4.6 - 3.6 < 1.0 in floats)
    assert plotted > 20, "the plots got no states"
    assert tasks.get(task).title in status
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        for shot in (first, *(shot for _, shot in later)):
            shutil.copy(shot, Path(SHOTS) / shot.name)


@pytest.mark.parametrize(
    ("variable", "value"), [("MM_VIEWER_FPS", "0"), ("MM_VIEWER_CAMERA", "a/b")]
)
def test_a_bad_setting_is_one_line_and_exit_code_2(variable, value):
    with python_module("services.viewer", env=_env("tcp/127.0.0.1:9", **{variable: value})) as p:
        assert p.proc.wait(timeout=30) == 2
    assert f"invalid setting {variable}" in p.output


def test_the_viewer_says_when_there_is_no_router():
    env = _env(f"tcp/127.0.0.1:{free_port()}", MM_BUS_CONNECT_TIMEOUT_MS="500")
    with python_module("services.viewer", env=env) as viewer:
        line = viewer.wait_for_line("error", timeout=30)
        assert "router" in line
        assert viewer.proc.wait(timeout=10) == 2
