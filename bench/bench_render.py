"""Offscreen renderers: build time, memory and frame time, MuJoCo's own against ours.

MuJoCo's ``Renderer`` makes its GL buffers for the model's whole offscreen buffer (the
door model asks for 3024 x 1680 with a 4096-texel shadow map); ``shared.render``'s are
made for the render's size, and without a shadow map where no shadows are drawn. Each
row is measured in a fresh process (the memory a process gives back is not reliable).
"""

from __future__ import annotations

import json
import subprocess
import sys

SIZE = (480, 360)
FRAMES = 20

_PROBE = r"""
import json, sys, time
import shared  # sets MUJOCO_GL before mujoco is imported
import mujoco
import numpy as np

model_name, way = sys.argv[1], sys.argv[2]
width, height = json.loads(sys.argv[3])
if model_name == "door":
    from shared.door_sim import DoorSim
    sim = DoorSim()
    model, data, camera = sim.model, sim.data, sim.task.cameras[0]
else:
    from shared import render, scene as sc
    s = render._scene(2.5)
    model, data, camera = s.model, mujoco.MjData(s.model), "closeup"
    mujoco.mj_forward(model, data)

def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20

before = rss_mb()
t0 = time.perf_counter()
if way == "mujoco":
    r = mujoco.Renderer(model, height=height, width=width)
    r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    draw = lambda: (r.update_scene(data, camera=camera), r.render())
else:
    from shared.render import ModelRenderer
    r = ModelRenderer(model, [camera], (width, height), shadows=way == "shadows")
    r.set_shadows(False)
    draw = lambda: r.render(data, camera)
build_s = time.perf_counter() - t0
draw()
times = []
for _ in range(int(sys.argv[4])):
    t = time.perf_counter()
    draw()
    times.append(time.perf_counter() - t)
print(json.dumps({"build_s": build_s, "rss_mb": rss_mb() - before,
                  "frame_ms": 1e3 * float(np.median(times))}))
"""

WAYS = {
    "mujoco": "mujoco.Renderer (the model's buffer)",
    "shadows": "ModelRenderer (its size, shadow map)",
    "plain": "ModelRenderer(shadows=False)",
}


def measure(model: str, way: str) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, model, way, json.dumps(SIZE), str(FRAMES)],
        capture_output=True, text=True, check=True, timeout=300,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    print(f"{SIZE[0]} x {SIZE[1]} frames, shadows off; each row a fresh process\n")
    print("| model | renderer | build [s] | memory [MB] | frame [ms] |")
    print("| --- | --- | ---: | ---: | ---: |")
    for model in ("door", "cap"):
        for way, label in WAYS.items():
            m = measure(model, way)
            print(
                f"| {model} | {label} | {m['build_s']:.2f} | {m['rss_mb']:.0f} "
                f"| {m['frame_ms']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
