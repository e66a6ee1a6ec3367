"""`python -m hzd_mjx.play`: drive the trained Cassie in MuJoCo's viewer with the keyboard.

    python -m hzd_mjx.play [--checkpoint PATH] [--model-xml FILE] [--scenario FILE_OR_NAME]
    python -m hzd_mjx.play --headless --scenario FILE_OR_NAME [--events FILE] [--csv OUT.csv] [--video OUT.mp4]

The controller is the numba kernel that trains and evaluates, at the paper's rates (0.5 ms physics, 1 ms
control) on the full collision model, one tick at a time (`play.session.Player`). Keys: arrows or W/A/S/D
change vx / vy by 0.1 m/s within the trained ranges, Q/E the yaw rate by 0.1 rad/s within +-0.5 (Q turns left,
counter-clockwise), space commands (0, 0, 0), keypad 8/2/4/6 (or 8/7/6/9)
push 40 N for 0.1 s forward/backward/left/right, R resets. A fall resets the robot by itself. Headless, the
same loop runs without a window for the scenario's duration, as fast as it goes, with key events from a
JSON file `[{"t": 1.0, "key": "w"}, ...]`. Exit status: 0 done, 1 the work failed, 2 bad input.

This module imports neither MuJoCo nor JAX at import time: MUJOCO_GL must be settled first.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time

from hzd_mjx import compile_cache
from hzd_mjx.evaluate import scenarios as scenarios_lib
from hzd_mjx.play import keys as keys_lib
from hzd_mjx.usage import ArgumentParser, UsageError, check_writable_file, help_epilog

DEFAULT_CHECKPOINT = pathlib.Path(__file__).resolve().parents[3] / "checkpoints" / "cassie_walk"
SYNC_HZ = 60.0  # viewer frames per second, at most, of the wall clock and of the play clock
OVERLAY_HZ = 5.0  # overlay updates per second of wall time
HELP_EXAMPLES = (
    "python -m hzd_mjx.play                                   # the shipped policy in MuJoCo's viewer",
    "python -m hzd_mjx.play --headless --scenario fixed_speed --csv out/play.csv --video out/play.mp4",
    "python -m hzd_mjx.play --headless --scenario varying_speed --events keys.json   # keys pressed from a file",
)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m hzd_mjx.play", description=__doc__.split("\n\n")[0],
                            formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(HELP_EXAMPLES))
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                        help="a checkpoint or training run directory (default: the shipped checkpoints/cassie_walk)")
    parser.add_argument("--model-xml", metavar="FILE", help="play on this Cassie MJCF instead of the project's full model")
    parser.add_argument("--headless", action="store_true", help="no window: play --scenario to its end")
    parser.add_argument("--scenario", metavar="FILE_OR_NAME",
                        help="a scenario file or built-in name (`python -m hzd_mjx.evaluate --list`) whose commands and "
                             "pushes play alongside the keys; required with --headless")
    parser.add_argument("--events", metavar="FILE", help="headless: key events, JSON [{\"t\": 1.0, \"key\": \"w\"}, ...]")
    parser.add_argument("--csv", metavar="FILE", help="headless: write evaluation's CSV columns at 200 Hz")
    parser.add_argument("--video", metavar="FILE", help="headless: render an MP4 (MUJOCO_GL=egl)")
    return parser


def load_events(path: str) -> list[tuple[float, str]]:
    """[(t s, key name)] of an event file; UsageError naming the file and the field."""
    where = f"--events {path}"
    try:
        data = json.loads(pathlib.Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"{where}: no such file") from None
    except json.JSONDecodeError as error:
        raise UsageError(f"{where}: not valid JSON: {error.msg} at line {error.lineno} column {error.colno}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise UsageError(f"{where}: cannot read: {error}") from None
    if not isinstance(data, list):
        raise UsageError(f"{where}: must be a JSON list of {{\"t\": seconds, \"key\": name}} objects")
    events = []
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise UsageError(f"{where}: [{i}]: must be an object {{\"t\": seconds, \"key\": name}}")
        unknown = sorted(set(item) - {"t", "key"})
        if unknown:
            raise UsageError(f"{where}: [{i}].{unknown[0]}: unknown field (fields: t, key)")
        t = item.get("t")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise UsageError(f"{where}: [{i}].t: must be a finite number of seconds >= 0, got {t!r}")
        key = item.get("key")
        if key not in keys_lib.KEY_NAMES:
            raise UsageError(f"{where}: [{i}].key: unknown key {key!r} (keys: {', '.join(keys_lib.KEY_NAMES)})")
        events.append((float(t), key))
    return events


def has_display() -> bool:
    return not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _check_args(args: argparse.Namespace) -> None:
    if not args.headless:
        for flag, value in (("--events", args.events), ("--csv", args.csv), ("--video", args.video)):
            if value:
                raise UsageError(f"{flag} needs --headless")
        if not has_display():
            raise UsageError("no display (DISPLAY and WAYLAND_DISPLAY are unset): the viewer needs one; "
                             "run with --headless --scenario FILE_OR_NAME [--events FILE] [--csv OUT] [--video OUT]")
    elif not args.scenario:
        raise UsageError("--headless needs --scenario FILE_OR_NAME (what to play, and for how long)")
    if not pathlib.Path(args.checkpoint).exists():
        raise UsageError(f"--checkpoint: no such file or directory: {args.checkpoint}")
    if args.model_xml and not pathlib.Path(args.model_xml).is_file():
        raise UsageError(f"--model-xml: no such file: {args.model_xml}")
    for flag, value in (("--csv", args.csv), ("--video", args.video)):
        if value:
            check_writable_file(value, flag)


def _load(args: argparse.Namespace):
    """(theta, eval config, model or None, scenario); UsageError with one line on bad input."""
    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import suite

    scenario = (scenarios_lib.load_scenario(args.scenario) if args.scenario else
                scenarios_lib.Scenario(name="play", duration_s=math.inf, commands=(scenarios_lib.Command(0.0, 0.0, 0.0),)))
    try:
        theta, config_dict, _ = checkpoint.load_params(args.checkpoint)
        config = config_lib.from_dict(config_dict)
    except Exception as error:  # noqa: BLE001 -- any failure to read it is bad input, said in one line
        reason = " ".join(str(error).split()).removeprefix("checkpoint: ") or error.__class__.__name__
        raise UsageError(f"--checkpoint {args.checkpoint}: cannot load: {reason}") from None
    config = suite.eval_config(config, scenario.dt or scenarios_lib.PAPER_PHYSICS_DT_S)
    model = None
    if args.model_xml:
        try:
            model = suite.load_model(args.model_xml, config.env.physics_dt_s)
            from hzd_mjx.backends import common

            common.ModelIndex.of(model)
        except Exception as error:  # noqa: BLE001 -- an MJCF that does not load or is not a Cassie is bad input
            reason = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
            raise UsageError(f"--model-xml {args.model_xml}: cannot play on it: {' '.join(str(reason).split())}") from None
    return theta, config, model, scenario


def run_headless(args: argparse.Namespace, player, events) -> int:
    from hzd_mjx.play import session

    num_ticks = scenarios_lib.num_ticks(player.scenario.duration_s, player.config.env.control_dt_s)
    start = time.perf_counter()
    session.run_events(player, num_ticks, events)
    wall_s = time.perf_counter() - start
    written = []
    if args.csv or args.video:
        traj = player.trajectory()
        if args.csv:
            from hzd_mjx.evaluate.trajectory import write_csv

            pathlib.Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
            written.append(str(write_csv(traj, args.csv)))
        if args.video:
            from hzd_mjx.evaluate.video import RenderUnavailable, render_video

            pathlib.Path(args.video).parent.mkdir(parents=True, exist_ok=True)
            try:
                written.append(str(render_video(player.model, traj.qpos, traj.rate_hz, args.video)))
            except RenderUnavailable as error:
                print(f"play: error: {error}", file=sys.stderr)
                return 1
    print(f"play: {player.time_s:.1f} s simulated in {wall_s:.1f} s (real-time factor {player.time_s / wall_s:.2f}), "
          f"{player.num_falls} fall(s)" + (f"; wrote {', '.join(written)}" if written else ""))
    return 0


def _overlay(player, rtf: float) -> tuple[str, str]:
    (cx, cy, cyaw), (vx, vy) = player.command, player.step_velocity
    labels = "command vx, vy\ncommand yaw rate\nstep velocity vx, vy\nreal-time factor\nfalls\ntime"
    values = (f"{cx:+.2f}, {cy:+.2f} m/s\n{cyaw:+.2f} rad/s\n{vx:+.2f}, {vy:+.2f} m/s\n{rtf:.2f}\n{player.num_falls}\n"
              f"{player.time_s:.1f} s")
    return labels, values


def run_viewer(player) -> int:
    """The viewer loop in real time: keys from the viewer's callback, its mouse perturbation added to pushes."""
    import queue

    import mujoco
    import mujoco.viewer

    pressed: queue.SimpleQueue = queue.SimpleQueue()

    def on_key(code: int) -> None:
        name = keys_lib.key_name(code)
        if name is not None:
            pressed.put(name)

    with mujoco.viewer.launch_passive(player.model, player.data, key_callback=on_key) as viewer:
        wall0, sim0 = time.perf_counter(), player.time_s
        window, overlay_due = (wall0, sim0), wall0  # (wall s, play s) at the last overlay; when the next is due
        frame_due, sim_frame_due = wall0, sim0  # the next frame, by the wall clock and by the play clock
        while viewer.is_running():
            names = []
            while not pressed.empty():
                names.append(pressed.get())
            player.tick(names)
            now = time.perf_counter()
            if now >= frame_due and player.time_s >= sim_frame_due:  # at most SYNC_HZ frames a second of either clock
                viewer.sync()  # the viewer clears xfrc_applied and writes its mouse perturbation there
                player.external_xfrc[:] = player.data.xfrc_applied
                frame_due, sim_frame_due = time.perf_counter() + 1.0 / SYNC_HZ, player.time_s + 1.0 / SYNC_HZ
                if now >= overlay_due:
                    rtf = (player.time_s - window[1]) / max(now - window[0], 1e-9)
                    window, overlay_due = (now, player.time_s), now + 1.0 / OVERLAY_HZ
                    labels, values = _overlay(player, rtf)
                    viewer.set_texts((mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT, labels,
                                      values))
            ahead = (player.time_s - sim0) - (now - wall0)
            if ahead > 0.002:
                time.sleep(ahead)
            elif ahead < -0.2:  # slower than real time: do not try to catch up later
                wall0, sim0 = now, player.time_s
    return 0


def main(argv: list[str] | None = None) -> int:
    compile_cache.configure()  # before JAX is first imported
    try:
        args = build_parser().parse_args(argv)
        _check_args(args)
        events = load_events(args.events) if args.events else []
        if args.headless:
            os.environ.setdefault("MUJOCO_GL", "egl" if args.video else "disable")
        theta, config, model, scenario = _load(args)
    except (UsageError, scenarios_lib.ScenarioError) as error:
        print(f"play: error: {error}", file=sys.stderr)
        return 2

    from hzd_mjx.play.session import Player

    record = bool(args.headless and (args.csv or args.video))
    player = Player(theta, config, scenario, model, record=record, record_qpos=bool(args.video))
    return run_headless(args, player, events) if args.headless else run_viewer(player)
