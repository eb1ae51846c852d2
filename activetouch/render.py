"""Frames of an evaluation episode from MuJoCo's offscreen renderer: a PNG strip and a GIF.

Rendering runs in a child process (`python -m activetouch.render NPZ OUT`) because MuJoCo picks
its OpenGL platform from MUJOCO_GL when it is first imported: the child tries MUJOCO_GL as set,
else egl (GPU or Mesa's surfaceless EGL), then osmesa (apt-get install -y libosmesa6). If none
works, `render_episode_strip` returns one line saying so and writes nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

EPISODE_PARAM_PREFIX = "episode_param_"  # keys of collect.Episodes.episode_params in a saved eval_*.npz


def episode_model_overrides(task, model, saved, episode: int) -> dict:
    """The model fields of one saved evaluation episode's object: its property (`saved["truth"]`)
    and, where the evaluation saved them (`episode_param_*` keys, e.g. the toppling object's
    drawn shape), the task's other drawn parameters; saved: the loaded eval_*.npz."""
    import jax.numpy as jnp

    prop = jnp.float32(saved["truth"][episode])
    drawn = {k[len(EPISODE_PARAM_PREFIX):]: jnp.asarray(saved[k][episode]) for k in saved.files
             if k.startswith(EPISODE_PARAM_PREFIX)}
    return task.model_overrides(model, prop, drawn)


def _frames(npz_path: str, episode: int, every: int, width: int, height: int) -> list[np.ndarray]:
    import mujoco

    import envs_mjx

    d = np.load(npz_path)
    task = str(d["task"])
    env = envs_mjx.make(task, backend="c", batch=1, nthread=1)
    model = env.world.model
    for field, value in episode_model_overrides(env.task, model, d, episode).items():
        getattr(model, field)[...] = np.asarray(value)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.40, 0.0, 0.25)  # between the arm and the object area (tip starts at x 0.45 m)
    cam.distance, cam.azimuth, cam.elevation = 1.05, 135.0, -12.0
    frames = []
    for qpos in d["qpos"][episode][::every]:
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=cam)
        frames.append(renderer.render().copy())
    renderer.close()
    env.close()
    return frames


def _write(frames: list[np.ndarray], out_png: str, gif: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strip = np.concatenate(frames[:8], axis=1)
    plt.imsave(out_png, strip)
    if gif:
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(os.path.splitext(out_png)[0] + ".gif", save_all=True, append_images=images[1:],
                       duration=100, loop=0)


def render_episode_strip(npz_path: str, out_png: str, episode: int = 0, timeout_s: float = 300) -> str:
    """Writes out_png (8 frames side by side) and a GIF beside it; returns a one-line message."""
    tried = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    errors = []
    for gl in tried:
        env = dict(os.environ, MUJOCO_GL=gl, PYOPENGL_PLATFORM=gl)
        proc = subprocess.run([sys.executable, "-m", "activetouch.render", npz_path, out_png, str(episode)],
                              env=env, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode == 0:
            return f"wrote {out_png} and {os.path.splitext(out_png)[0]}.gif (MUJOCO_GL={gl})"
        errors.append(f"{gl}: {(proc.stderr.strip().splitlines() or ['failed'])[-1][:120]}")
    return f"no OpenGL for MuJoCo's renderer ({'; '.join(errors)}); frames not written, plots are"


if __name__ == "__main__":
    npz, out, ep = sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 0
    _write(_frames(npz, ep, every=3, width=320, height=240), out, gif=True)
