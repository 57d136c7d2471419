"""Offscreen rendering of hand postures and simulation states to PNG and MP4.

Headless by default: ``MUJOCO_GL=egl`` unless a display exists or the caller
set it (``osmesa`` after ``apt-get install libosmesa6`` is the fallback);
``shared/__init__.py`` sets the default before the first ``import mujoco``.

A GL context belongs to the thread that created it: create a
:class:`SceneRenderer` in the thread that renders, and close it there.

Example:
    >>> frames = render_postures(np.zeros((2, 24)), cap_radius_cm=1.5, size=(160, 120))
    >>> frames[0].shape
    (120, 160, 3)
"""

from __future__ import annotations

import functools
import io
import os
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from shared import scene as sc
from shared.errors import OperationError


class RenderError(OperationError):
    """Rendering is unavailable or was asked for something that does not exist."""


_BUILD_LOCK = threading.Lock()  # renderers borrow their model's visual settings to build


class ModelRenderer:
    """An offscreen renderer bound to one MuJoCo model and its named cameras.

    Args:
        model: the compiled model to draw.
        cameras: the camera names a render may ask for.
        size: (width, height) [px]; at most the model's offscreen buffer.
        shadows: draw shadows and reflections (:meth:`set_shadows` turns them off and
            on again); False makes a renderer that never draws them, built faster.

    The GL buffers are made for ``size``, not for the model's whole offscreen buffer (the
    door model asks for 3024 x 1680 and a 4096-texel shadow map), and without a shadow
    map when ``shadows`` is False: the same frames, in a fraction of the memory and
    sooner (``python -m bench.run_all render``).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[str],
        size: tuple[int, int] = (640, 480),
        *,
        shadows: bool = True,
    ) -> None:
        width, height = size
        self.model = model
        self.cameras = tuple(cameras)
        buffer, quality = model.vis.global_, model.vis.quality
        if width > buffer.offwidth or height > buffer.offheight:
            raise RenderError(
                f"a {width} x {height} render is larger than the model's offscreen buffer "
                f"({buffer.offwidth} x {buffer.offheight})"
            )
        try:
            # The context is sized from the model: borrow its visual settings for the
            # build, under a lock, as other renderers of the same model may be built
            # in other threads (a GL context's buffers are fixed when it is made).
            with _BUILD_LOCK:
                saved = buffer.offwidth, buffer.offheight, quality.shadowsize
                buffer.offwidth, buffer.offheight = width, height
                if not shadows:
                    quality.shadowsize = 1  # never sampled: the shadow flag stays off
                try:
                    self._renderer = mujoco.Renderer(model, height=height, width=width)
                finally:
                    buffer.offwidth, buffer.offheight, quality.shadowsize = saved
        except Exception as exc:  # noqa: BLE001 - GL problems surface in many types
            raise RenderError(
                f"cannot create an offscreen renderer (MUJOCO_GL="
                f"{os.environ.get('MUJOCO_GL', '')}): {exc}; headless machines "
                "need EGL or OSMesa (apt-get install libosmesa6, MUJOCO_GL=osmesa)"
            ) from exc
        self.size = (width, height)
        self.shadow_map = shadows
        self.set_shadows(shadows)

    def render(self, data: mujoco.MjData, camera: str | None = None) -> np.ndarray:
        """RGB frame (height, width, 3) uint8 of ``data`` from a named camera (default:
        the first)."""
        camera = camera or self.cameras[0]
        if camera not in self.cameras:
            raise RenderError(f"unknown camera {camera!r}; cameras: {', '.join(self.cameras)}")
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render().copy()

    def set_shadows(self, on: bool) -> None:
        """Shadows and reflections on or off: off draws a frame ~8x faster (a live view).
        RenderError if turned on in a renderer made with ``shadows=False``."""
        if on and not self.shadow_map:
            raise RenderError("this renderer was made without shadows (shadows=False)")
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(on)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(on)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> ModelRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SceneRenderer(ModelRenderer):
    """An offscreen renderer bound to one compiled cap-turning scene.

    Args:
        scene: the compiled scene to draw.
        size: (width, height) [px]; at most the model's offscreen buffer (1280 x 960).
    """

    def __init__(
        self, scene: sc.Scene, size: tuple[int, int] = (640, 480), *, shadows: bool = True
    ) -> None:
        super().__init__(scene.model, sc.CAMERAS, size, shadows=shadows)
        self.scene = scene

    def render(self, data: mujoco.MjData, camera: str | None = "closeup") -> np.ndarray:
        return super().render(data, camera)

    def render_posture(self, q: np.ndarray, camera: str = "closeup") -> np.ndarray:
        """RGB frame of the hand in posture ``q`` (kinematics only, cap at angle 0)."""
        data = mujoco.MjData(self.scene.model)
        sc.set_posture(self.scene, data, q)
        mujoco.mj_forward(self.scene.model, data)
        return self.render(data, camera)


def render_postures(
    postures: np.ndarray | Sequence[Sequence[float]],
    cap_radius_cm: float = 1.5,
    camera: str = "closeup",
    size: tuple[int, int] = (320, 240),
    shadows: bool = False,
) -> list[np.ndarray]:
    """Draw each (24,) posture of ``postures`` (n, 24) with a cap of the given radius.

    This is what the paper's Fig. 4 shows (a posture grid drawn with one
    reference cap, r = 1.5 cm). Returns a list of RGB arrays (height, width, 3).
    Shadows are off by default: several times faster with a headless machine's
    software GL, and a posture thumbnail is as clear without them.
    """
    q = np.asarray(postures, dtype=np.float64)
    if q.ndim == 1:
        q = q[None, :]
    scene = _scene(float(cap_radius_cm))
    data = mujoco.MjData(scene.model)
    with SceneRenderer(scene, size, shadows=shadows) as renderer:
        frames = []
        for row in q:
            sc.set_posture(scene, data, row)
            mujoco.mj_forward(scene.model, data)
            frames.append(renderer.render(data, camera))
        return frames


@functools.lru_cache(maxsize=4)
def _scene(cap_radius_cm: float) -> sc.Scene:
    """The compiled scene of a cap radius, built once per process (seconds on a busy
    machine; the model is only read when drawing, the posture lives in the MjData)."""
    return sc.build_scene(sc.SceneParams(cap_radius_cm=cap_radius_cm))


def to_png(frame: np.ndarray) -> bytes:
    """PNG bytes of an RGB frame (height, width, 3) uint8."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    path.write_bytes(to_png(frame))
    return path


def grid(frames: Sequence[np.ndarray], columns: int, pad: int = 2) -> np.ndarray:
    """Tile equally sized frames row by row into one image (white padding)."""
    if not frames:
        raise ValueError("no frames to tile")
    h, w, _ = frames[0].shape
    rows = -(-len(frames) // columns)
    out = np.full((rows * (h + pad) + pad, columns * (w + pad) + pad, 3), 255, np.uint8)
    for i, frame in enumerate(frames):
        r, c = divmod(i, columns)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        out[y : y + h, x : x + w] = frame
    return out


def write_mp4(frames: Iterable[np.ndarray], path: str | Path, fps: float = 25.0) -> Path:
    """Write RGB frames to an H.264 MP4 (imageio-ffmpeg's bundled ffmpeg)."""
    import imageio.v2 as imageio

    path = Path(path)
    with imageio.get_writer(
        path, fps=fps, codec="libx264", quality=7, macro_block_size=8, pixelformat="yuv420p"
    ) as writer:
        n = 0
        for frame in frames:
            writer.append_data(np.asarray(frame, dtype=np.uint8))
            n += 1
    if n == 0:
        path.unlink(missing_ok=True)
        raise ValueError("no frames to write")
    return path
