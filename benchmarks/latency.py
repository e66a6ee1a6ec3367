"""Control latency: one robot's control step (policy + controller tick) in microseconds, on one CPU core.

    python benchmarks/latency.py                   # both paths, 5000 ticks, 3 repeats
    python benchmarks/latency.py --ticks 20000 --json latency.json

Paths:
  jax_jit        `hzd.controller.tick` jitted for one robot on the CPU, called from Python with the robot's
                 state as NumPy arrays and the targets copied back to NumPy: what a control loop pays.
  export         `hzd_mjx.export`: the numba kernel's controller (`kernel.controller.tick_robot`), no XLA,
                 same inputs and outputs.
Both run the same sequence of robot states (the standing pose with noise, the clock advancing one
control tick per call, so the legs swap and the mid-step capture happens on schedule).

The process is pinned to one core (--core), XLA to one thread and JAX to the CPU before JAX starts. Per-call times
are measured one by one: median, 99th percentile and maximum, each the median over --repeats runs. The
paper's claim is real time at 1 kHz on one CPU process: a control step well under 1000 us.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000, help="timed control steps per run")
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: no pinning)")
    parser.add_argument("--config", default=None, help="preset or YAML (default: the package defaults, 1 kHz control)")
    parser.add_argument("--paths", nargs="+", choices=("jax_jit", "export"), default=["jax_jit", "export"])
    parser.add_argument("--json", metavar="FILE", help="write the rows as a JSON list")
    return parser.parse_args(argv)


def pin_to_one_core(core: int) -> int | None:
    """Pins this process to `core` and XLA's CPU client to one thread; call before importing jax."""
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1".strip()
    if core < 0 or not hasattr(os, "sched_setaffinity"):
        return None
    available = sorted(os.sched_getaffinity(0))
    core = available[core % len(available)]
    os.sched_setaffinity(0, {core})
    return core


def robot_states(config, num: int, seed: int = 0) -> list:
    """num RobotStates (NumPy float32): the standing pose with noise, time advancing one tick per state."""
    import mujoco
    import numpy as np

    from hzd_mjx.backends import common
    from hzd_mjx.robot import cassie
    from hzd_mjx.types import RobotState

    model = common.make_training_model(config)
    layout = common.ModelIndex.of(model).layout
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    data.qpos[:] = cassie.standing_qpos(model)
    mujoco.mj_forward(model, data)
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    states = []
    for k in range(num):
        noise = lambda scale, n: rng.normal(0.0, scale, n)  # noqa: E731
        quat = data.qpos[3:7] + noise(0.02, 4)
        states.append(RobotState(
            time_s=np.float32(k * config.env.control_dt_s), pelvis_pos=f32(data.qpos[0:3] + noise(0.01, 3)),
            pelvis_quat=f32(quat / np.linalg.norm(quat)), pelvis_linvel=f32(noise(0.2, 3)), pelvis_angvel=f32(noise(0.3, 3)),
            joint_q=f32(data.qpos[layout.joint_qpos] + noise(0.02, 14)), joint_dq=f32(noise(0.5, 14)),
            foot_pos=f32(data.site_xpos[layout.foot_sites] + noise(0.005, (2, 3))),
            com_pos=f32(data.subtree_com[layout.pelvis_body]),
        ))
    return states


def make_paths(config, theta, names: list[str]) -> dict:
    """name -> (init(robot, command) -> state, step(state, robot, command) -> state), NumPy in and out."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from hzd_mjx import export
    from hzd_mjx.hzd import policy as policy_lib
    from hzd_mjx.hzd import controller

    paths = {}
    if "jax_jit" in names:
        policy = policy_lib.make_policy(config.policy)
        tick = jax.jit(controller.make_tick_fn(config.controller, policy, config.env.control_dt_s))
        theta_device = jnp.asarray(theta)

        def jax_step(state, robot, command):
            state, targets = tick(theta_device, state, robot, command)
            jax.tree.map(np.asarray, targets)  # the PD targets back on the host, as a robot needs them
            return state

        paths["jax_jit"] = (lambda robot, command: controller.init_state(config.controller, robot, jnp.asarray(command)),
                            jax_step)
    if "export" in names:
        host_controller = export.make_controller(config, theta)

        def export_step(state, robot, command):
            state, targets = host_controller.tick(state, robot, command)
            return state

        paths["export"] = (host_controller.init_state, export_step)
    return paths


def run_once(init, step, robots: list, command, warmup: int) -> list[float]:
    """Per-call wall times (s) of step over robots[warmup:], after warmup untimed calls."""
    state = init(robots[0], command)
    times = []
    clock = time.perf_counter
    for k, robot in enumerate(robots):
        start = clock()
        state = step(state, robot, command)
        if k >= warmup:
            times.append(clock() - start)
    return times


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    core = pin_to_one_core(args.core)
    import jax
    import numpy as np

    jax.config.update("jax_platforms", "cpu")  # the claim is about one CPU process, also on a GPU machine

    from hzd_mjx import config as config_lib
    from hzd_mjx.hzd import policy as policy_lib

    config = config_lib.load_config(args.config)
    policy = policy_lib.make_policy(config.policy)
    theta = np.asarray(policy.init(jax.random.PRNGKey(0)))
    robots = robot_states(config, args.warmup + args.ticks)
    command = np.float32([0.5, 0.0, 0.0])
    paths = make_paths(config, theta, args.paths)

    rows = []
    for name, (init, step) in paths.items():
        runs = [run_once(init, step, robots, command, args.warmup) for _ in range(args.repeats)]
        us = lambda f: statistics.median(f(run) for run in runs) * 1e6  # noqa: E731
        rows.append({
            "path": name,
            "device": f"cpu core {core}" if core is not None else "cpu (unpinned)",
            "batch": 1,
            "control_dt_s": config.env.control_dt_s,
            "ticks": args.ticks,
            "repeats": args.repeats,
            "median_us": us(statistics.median),
            "mean_us": us(statistics.fmean),
            "p99_us": us(lambda run: percentile(run, 99)),
            "max_us": us(max),
            "loadavg": round(os.getloadavg()[0], 2),
        })
    print(f"{'path':>13} | {'median us':>10} | {'mean us':>9} | {'p99 us':>9} | {'max us':>9}")
    for row in rows:
        print(f"{row['path']:>13} | {row['median_us']:>10.1f} | {row['mean_us']:>9.1f} | {row['p99_us']:>9.1f} | {row['max_us']:>9.1f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
