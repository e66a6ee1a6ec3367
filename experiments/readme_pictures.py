"""Regenerates the README's pictures from a checkpoint: a filmstrip of the policy walking and its training curve.

    python experiments/readme_pictures.py                                   # docs/images/ from checkpoints/cassie_walk
    python experiments/readme_pictures.py --out /tmp/pictures --frames 3 --width 160 --height 200

The filmstrip: the policy walks the built-in `fixed_speed` command (0.5 m/s) at the paper's rates on the
full collision model (`hzd_mjx.evaluate.runner.simulate`, the numba kernel that evaluates), and `--frames`
poses, `--spacing-s` apart from `--start-s` on, are rendered offscreen side by side from a camera that
follows the pelvis from the robot's left (`mujoco.Renderer`; MUJOCO_GL=egl unless already set). The PNG is
quantized to 256 colours, a few hundred KB at most at the default size. The training curve is
`python -m hzd_mjx.curve` of the checkpoint's run directory (its metrics.jsonl).

Writes OUT/walk_filmstrip.png and OUT/training_curve.png. Where offscreen rendering is unavailable, the
curve is still written and one line on stderr says why the filmstrip is not. Exit status: 0 both written,
1 the filmstrip could not be rendered (or the work failed), 2 bad input; errors are one line.
"""

from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINT = REPO / "checkpoints" / "cassie_walk"
DEFAULT_OUT = REPO / "docs" / "images"
FILMSTRIP = "walk_filmstrip.png"
CURVE = "training_curve.png"
SCENARIO = "fixed_speed"
CAMERA_DISTANCE_M = 2.0
CAMERA_HEIGHT_M = 0.5  # the point the camera looks at: above the pelvis's floor position, mid-leg
CAMERA_ELEVATION_DEG = -10.0
CAMERA_AZIMUTH_DEG = 90.0  # looking along -y from the robot's left: it walks left to right


def build_parser() -> argparse.ArgumentParser:
    from hzd_mjx import usage

    parser = usage.ArgumentParser(
        prog="python experiments/readme_pictures.py", description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  python experiments/readme_pictures.py\n"
               "  python experiments/readme_pictures.py --out /tmp/pictures --frames 3 --width 160 --height 200")
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                        help="a checkpoint or run directory with metrics.jsonl (default: checkpoints/cassie_walk)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="where the PNGs go (default: docs/images)")
    parser.add_argument("--frames", type=int, default=6, help="poses in the filmstrip (default 6)")
    parser.add_argument("--start-s", type=float, default=6.0, help="time of the first pose, s (default 6)")
    parser.add_argument("--spacing-s", type=float, default=0.12, help="time between poses, s (default 0.12)")
    parser.add_argument("--width", type=int, default=240, help="width of one pose, pixels (default 240)")
    parser.add_argument("--height", type=int, default=320, help="height of the strip, pixels (default 320)")
    return parser


def check_args(args: argparse.Namespace) -> None:
    """Raises usage.UsageError naming the option for a value out of range."""
    from hzd_mjx import usage

    if not 1 <= args.frames <= 20:
        raise usage.UsageError(f"--frames: must be 1 to 20, got {args.frames}")
    for name in ("start_s", "spacing_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value >= 0):
            raise usage.UsageError(f"--{name.replace('_', '-')}: must be a finite number >= 0, got {value}")
    if args.spacing_s <= 0 and args.frames > 1:
        raise usage.UsageError("--spacing-s: must be > 0 with more than one frame")
    for name in ("width", "height"):
        if not 16 <= getattr(args, name) <= 640:
            raise usage.UsageError(f"--{name}: must be 16 to 640 pixels, got {getattr(args, name)}")
    usage.check_writable_dir(args.out, "--out")


def render_unavailable() -> str | None:
    """None when offscreen rendering works here under MUJOCO_GL, else a one-line reason."""
    from hzd_mjx.evaluate.video import probe_backend

    return probe_backend()


def pose_times(start_s: float, spacing_s: float, frames: int) -> list[float]:
    """The times (s) of the filmstrip's poses."""
    return [start_s + i * spacing_s for i in range(frames)]


def filmstrip(checkpoint: str, path: pathlib.Path, times_s: list[float], width: int, height: int) -> pathlib.Path:
    """Simulates the checkpoint's policy on the `fixed_speed` command until the last of `times_s` and writes
    the poses at those times side by side as one PNG (height x width * len(times_s), 256 colours)."""
    import dataclasses

    import mujoco
    import numpy as np
    from PIL import Image

    from hzd_mjx import checkpoint as checkpoint_lib
    from hzd_mjx import config as config_lib
    from hzd_mjx.evaluate import runner, scenarios, suite
    from hzd_mjx.robot import cassie, names

    theta, config_dict, _ = checkpoint_lib.load_params(checkpoint)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    scenario = dataclasses.replace(scenarios.builtin_scenarios()[SCENARIO], pushes=(), track_last_s=None,
                                   duration_s=max(times_s) + 0.1)
    traj = runner.simulate(scenario, theta, config, record_qpos=True)
    if traj.t[-1] < max(times_s):
        raise RuntimeError(f"the policy fell at t = {traj.t[-1]:.2f} s, before the last pose ({max(times_s):.2f} s)")
    model = cassie.make_model("full", timestep=config.env.physics_dt_s)
    model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = CAMERA_DISTANCE_M, CAMERA_AZIMUTH_DEG, CAMERA_ELEVATION_DEG
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, names.PELVIS_BODY)
    renderer = mujoco.Renderer(model, height=height, width=width)
    images = []
    try:
        for time_s in times_s:
            data.qpos[:] = traj.qpos[int(np.argmin(np.abs(traj.t - time_s)))]
            mujoco.mj_forward(model, data)
            camera.lookat[:] = (*data.xpos[pelvis, :2], CAMERA_HEIGHT_M)
            renderer.update_scene(data, camera=camera)
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    strip = Image.fromarray(np.concatenate(images, axis=1))
    strip.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    return path


def training_curve(checkpoint: str, path: pathlib.Path) -> pathlib.Path:
    """`python -m hzd_mjx.curve` of the checkpoint's run directory, written to `path`."""
    from hzd_mjx import checkpoint as checkpoint_lib
    from hzd_mjx import curve

    run_dir = pathlib.Path(checkpoint)
    if not (run_dir / "metrics.jsonl").exists():  # a checkpoint directory: its run directory holds the records
        run_dir = checkpoint_lib.resolve_checkpoint(checkpoint).parent
    if curve.main([str(run_dir), "--out", str(path), "--title", run_dir.name]) != 0:
        raise RuntimeError(f"python -m hzd_mjx.curve {run_dir} failed")
    return path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported, which picks the GL backend
    from hzd_mjx import usage

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        check_args(args)
    except usage.UsageError as error:
        print(f"error: {error}", file=sys.stderr)
        return usage.EXIT_USAGE
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        problem = render_unavailable()
        written = [training_curve(args.checkpoint, out / CURVE)]
        if problem is None:
            written.append(filmstrip(args.checkpoint, out / FILMSTRIP,
                                     pose_times(args.start_s, args.spacing_s, args.frames), args.width, args.height))
    except Exception as error:  # noqa: BLE001 -- one line, not a traceback
        print(f"error: readme_pictures: {' '.join(str(error).split()) or type(error).__name__}", file=sys.stderr)
        return usage.EXIT_FAILURE
    for path in written:
        print(f"{path}: {path.stat().st_size / 1024:.0f} KB")
    if problem is not None:
        print(f"readme_pictures: no filmstrip, offscreen rendering is unavailable: {problem}", file=sys.stderr)
        return usage.EXIT_FAILURE
    return 0


if __name__ == "__main__":
    sys.exit(main())
