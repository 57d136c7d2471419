"""Offscreen rendering to PNG and MP4 (headless EGL)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from shared import render
from shared.capturn import CapTurnCycle


def hand_pixel_fraction(frame: np.ndarray) -> float:
    """Share of light, colourless pixels: the hand's material (the scene has no other)."""
    f = frame.astype(int)
    light = f.min(axis=2) > 150
    grey = (f.max(axis=2) - f.min(axis=2)) < 30
    return float(np.mean(light & grey))


def test_render_postures_png_and_mp4(tmp_path: Path) -> None:
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    postures = np.array([cycle.posture_at(p) for p in (0.0, 0.4)])
    frames = render.render_postures(postures, cap_radius_cm=2.5, camera="closeup", size=(160, 120))
    assert [f.shape for f in frames] == [(120, 160, 3)] * 2
    assert all(hand_pixel_fraction(f) > 0.05 for f in frames)
    assert not np.array_equal(frames[0], frames[1])
    png = render.to_png(frames[1])
    assert Image.open(io.BytesIO(png)).size == (160, 120)
    out = render.write_mp4(frames * 5, tmp_path / "cycle.mp4", fps=10)
    assert out.stat().st_size > 1000
    tiled = render.grid(frames, columns=2)
    assert tiled.shape[1] > 2 * 160


def _plain_frame(model, data, camera: str, size: tuple[int, int], shadows: bool) -> np.ndarray:
    """A frame from MuJoCo's own renderer, built for the model's whole offscreen buffer."""
    import mujoco

    width, height = size
    with mujoco.Renderer(model, height=height, width=width) as plain:
        plain.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        plain.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(shadows)
        plain.update_scene(data, camera=camera)
        return plain.render().copy()


def test_buffers_sized_to_the_render_draw_the_same_frames() -> None:
    """The renderer builds its GL buffers for its own size (and without a shadow map when
    it never draws shadows): pixel for pixel what MuJoCo's renderer draws with the model's
    full offscreen buffer, for the cap scene and the door model, shadows on and off."""
    import mujoco

    from shared import scene as sc
    from shared.door_sim import DoorSim

    cycle = CapTurnCycle(cap_radius_cm=2.5)
    scene = render._scene(2.5)
    cap_data = mujoco.MjData(scene.model)
    sc.set_posture(scene, cap_data, cycle.posture_at(0.4))
    mujoco.mj_forward(scene.model, cap_data)
    door = DoorSim()
    door.step(50)
    cases = [(scene.model, cap_data, "closeup"), (door.model, door.data, door.task.cameras[0])]
    for model, data, camera in cases:
        before = (model.vis.global_.offwidth, model.vis.global_.offheight,
                  model.vis.quality.shadowsize)  # fmt: skip
        for shadows in (True, False):
            with render.ModelRenderer(model, [camera], (200, 150), shadows=shadows) as ours:
                frame = ours.render(data, camera)
            assert np.array_equal(frame, _plain_frame(model, data, camera, (200, 150), shadows))
        after = (model.vis.global_.offwidth, model.vis.global_.offheight,
                 model.vis.quality.shadowsize)  # fmt: skip
        assert after == before  # the model's own settings are given back


def test_a_renderer_without_shadows_refuses_them_and_sizes_are_checked() -> None:
    scene = render._scene(2.5)
    with render.SceneRenderer(scene, (160, 120), shadows=False) as r:
        r.set_shadows(False)
        with pytest.raises(render.RenderError, match="without shadows"):
            r.set_shadows(True)
    too_big = (scene.model.vis.global_.offwidth + 1, 120)
    with pytest.raises(render.RenderError, match="larger than the model's offscreen buffer"):
        render.SceneRenderer(scene, too_big)
