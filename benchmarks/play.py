"""Real-time factor of `python -m hzd_mjx.play`'s loop, headless, on one CPU core, without rendering.

    python benchmarks/play.py                      # 20 s of walking at 0.5 m/s, 3 repeats
    python benchmarks/play.py --seconds 10 --json play.json

The loop is `play.session.Player.tick` (the numba kernel's tick on one MjData, then two 0.5-ms physics
steps per 1-ms control tick: the paper's rates, full collision model), driven by `run_events` with no keys,
nothing recorded. The real-time factor is simulated seconds per wall second (>= 1: the viewer can keep up);
the figure is the median over --repeats runs, after a warm-up that compiles what needs compiling.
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
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", default="fixed_speed", help="scenario file or built-in name (its commands and pushes)")
    parser.add_argument("--checkpoint", default=str(pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"))
    parser.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: no pinning)")
    parser.add_argument("--json", metavar="FILE", help="write the result as JSON")
    return parser.parse_args(argv)


def pin_to_one_core(core: int) -> int | None:
    """One core, one numba thread, one XLA thread (latency.py's pinning); call before numba and jax are imported."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ.setdefault("MUJOCO_GL", "disable")
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from latency import pin_to_one_core as pin

    return pin(core)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    core = pin_to_one_core(args.core)

    import dataclasses

    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import scenarios, suite
    from hzd_mjx.play import session

    theta, config_dict, _ = checkpoint.load_params(args.checkpoint)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    scenario = dataclasses.replace(scenarios.load_scenario(args.scenario), duration_s=args.seconds)
    num_ticks = scenarios.num_ticks(args.seconds, config.env.control_dt_s)
    rates, falls = [], 0
    for repeat in range(args.repeats + 1):  # the first run warms up
        player = session.Player(theta, config, scenario)
        ticks = num_ticks if repeat else min(num_ticks, 500)
        start = time.perf_counter()
        session.run_events(player, ticks)
        wall_s = time.perf_counter() - start
        if repeat:
            rates.append(player.time_s / wall_s)
            falls += player.num_falls
    result = {
        "benchmark": "play_headless_loop", "core": core, "numba_threads": 1, "simulated_s": args.seconds,
        "physics_dt_s": config.env.physics_dt_s, "control_dt_s": config.env.control_dt_s, "model": "full",
        "scenario": scenario.name, "repeats": args.repeats, "real_time_factor": statistics.median(rates),
        "real_time_factor_runs": rates, "tick_us": 1e6 * config.env.control_dt_s / statistics.median(rates),
        "falls": falls,
    }
    print(f"play loop, 1 core: real-time factor {result['real_time_factor']:.2f} (runs: "
          f"{', '.join(f'{r:.2f}' for r in rates)}; {result['tick_us']:.0f} us per 1-ms tick), {falls} fall(s)")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
