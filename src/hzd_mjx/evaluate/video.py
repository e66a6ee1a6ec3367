"""MP4 videos of a run, rendered offscreen with `mujoco.Renderer`.

MuJoCo picks its OpenGL backend from MUJOCO_GL when `mujoco` is first imported; the evaluation CLI
sets MUJOCO_GL=egl (unless already set) before any import. On a machine without a GPU, EGL comes
from Mesa's software renderer: `apt-get install -y libegl1 libgl1 libgles2`. When no backend
works, `render_video` raises `RenderUnavailable` with a one-line explanation instead of crashing.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import warnings

import numpy as np

# mujoco (and hzd_mjx.robot, which imports it) is imported inside the functions: importing mujoco
# picks, and for a broken backend can fail on, the GL backend, which the CLI first checks with
# `probe_backend`.


class RenderUnavailable(RuntimeError):
    """No OpenGL backend could render; the message says why and what to install."""


_PROBE = "import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 16, 16); r.render(); r.close()"


def probe_backend(timeout_s: float = 120.0) -> str | None:
    """Tries offscreen rendering in a fresh Python under the current MUJOCO_GL; None if it works,
    else a one-line reason. (A broken backend can make `import mujoco` itself fail, so the check
    runs in a child process.)"""
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"video: offscreen rendering with MUJOCO_GL={backend!r} did not finish in {timeout_s:g} s"
    if done.returncode == 0:
        return None
    lines = [line.strip() for line in done.stderr.strip().splitlines() if line.strip()]
    reason = lines[-1] if lines else f"exit status {done.returncode}"
    return (f"video: no OpenGL backend works (MUJOCO_GL={backend!r}: {reason}); "
            "set MUJOCO_GL=egl and install libegl1 libgl1 libgles2")


def _make_renderer(model, width: int, height: int):
    import mujoco

    backend = os.environ.get("MUJOCO_GL", "")
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError:
        raise
    except Exception as error:  # noqa: BLE001 -- any GL failure means "cannot render here"
        reason = " ".join(str(error).split()) or error.__class__.__name__
        raise RenderUnavailable(
            f"video: no OpenGL backend works (MUJOCO_GL={backend!r}: {reason}); "
            "set MUJOCO_GL=egl and install libegl1 libgl1 libgles2") from None


def _tracking_camera(model, body: str):
    import mujoco

    camera = mujoco.MjvCamera()
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = body_id if body_id >= 0 else min(1, model.nbody - 1)
    camera.distance = 3.0
    camera.azimuth = 90.0  # looking along -y: the robot walks left to right
    camera.elevation = -15.0
    return camera


def render_video(model, qpos: np.ndarray, rate_hz: float, path: str | pathlib.Path, fps: float = 30.0,
                 width: int = 640, height: int = 480, track_body: str | None = None, effects: bool = False) -> pathlib.Path:
    """Writes an MP4 of a run's poses, played in real time.

    Args:
      model: the mujoco.MjModel the poses are of.
      qpos: (T, nq) the poses.
      rate_hz: the poses' sample rate.
      path: the MP4 to write.
      fps: the video's frame rate.
      width, height: the frames' size, pixels.
      track_body: the body the camera follows (default: Cassie's pelvis; body 1 if the model has none).
      effects: shadows and reflections (slow without a GPU).

    Returns:
      path.

    Raises:
      RenderUnavailable: no OpenGL backend works.
      ValueError: bad arguments.
    """
    import imageio.v2 as imageio
    import mujoco

    from hzd_mjx.robot import names

    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq or len(qpos) == 0:
        raise ValueError(f"video: qpos must have shape (T >= 1, nq={model.nq}), got {qpos.shape}")
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        raise ValueError(f"video: {width}x{height} exceeds the model's offscreen buffer "
                         f"{model.vis.global_.offwidth}x{model.vis.global_.offheight} (visual/global offwidth, offheight)")
    # Shadows and reflections make Mesa's software renderer about 5x slower (0.2 vs 0.04 s a frame).
    off_flags = () if effects else (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION)
    stride = max(1, int(round(rate_hz / fps)))
    renderer = _make_renderer(model, width, height)
    data = mujoco.MjData(model)
    camera = _tracking_camera(model, track_body or names.PELVIS_BODY)
    path = pathlib.Path(path)
    try:
        # The writer starts ffmpeg by fork + exec at its first frame; JAX's fork warning does not tell that apart.
        with warnings.catch_warnings(), imageio.get_writer(path, fps=rate_hz / stride, codec="libx264",
                                                           macro_block_size=16, ffmpeg_log_level="error") as writer:
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            for pose in qpos[::stride]:
                data.qpos[:] = pose
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=camera)
                for flag in off_flags:
                    renderer.scene.flags[flag] = False
                writer.append_data(renderer.render())
    finally:
        renderer.close()
    return path
