"""Does the dominant Floquet multiplier predict how fast a small push dies out?

    python benchmarks/floquet_decay.py                       # the shipped policy at 0.5 m/s, 5 push seeds
    python benchmarks/floquet_decay.py --speeds 0 0.5 1.0 --seeds 3 --json floquet_decay.json

Per speed: the full-state finite-difference stride map (`stability.gait_floquet`, Newton shooting to the
fixed point) gives the largest |multiplier|; then, for each push seed, 16 simulations with one 10-20 N,
0.1-s push each once the gait has walked as long as the map did (`stability.record_strides`, `--settle-s`)
give the measured decay per stride (`stability.decay_factor`: the median over the runs of the log-linear slope
of the deviation's norm) and the stride map fitted to the same deviations (`stability.fit_stride_map`).
Printed per seed, with |measured - largest multiplier|.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import time

import numpy as np

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(SHIPPED), help="checkpoint or run directory (default: shipped)")
    parser.add_argument("--speeds", nargs="+", type=float, default=[0.5], help="walking speeds, m/s")
    parser.add_argument("--seeds", type=int, default=5, help="push seeds (16 pushed runs each)")
    parser.add_argument("--runs", type=int, default=16, help="pushed runs per seed")
    parser.add_argument("--strides", type=int, default=14, help="strides recorded after the pushes")
    parser.add_argument("--settle-s", type=float, default=None,
                        help="s walked before the pushes (default: where the finite-difference map's fixed point was, as "
                             "`python -m hzd_mjx.evaluate` does)")
    parser.add_argument("--threads", type=int, default=0, help="numba threads (0: every core)")
    parser.add_argument("--json", metavar="FILE", help="write the rows as JSON")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.runs < 3 or args.strides < 3:
        parser.error("--seeds must be >= 1, --runs and --strides >= 3")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.backends import common
    from hzd_mjx.evaluate import stability, suite

    theta, config_dict, _ = checkpoint.load_params(args.checkpoint)
    theta = np.asarray(theta)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    model = common.make_training_model(config)
    rows = []
    for speed in args.speeds:
        start = time.perf_counter()
        analysis = stability.gait_floquet(theta, config, model, speed, stability.FloquetSettings(check_steps=False),
                                          args.threads)
        fd_s = time.perf_counter() - start
        if "max_abs" not in analysis:
            print(f"{speed:g} m/s: {analysis.get('refused')}")
            rows.append({"speed": speed, "refused": analysis.get("refused")})
            continue
        largest = analysis["max_abs"]
        print(f"{speed:g} m/s: largest |multiplier| {largest:.3f} (residual {analysis['residual']:.4f}, "
              f"{fd_s:.0f} s); dominant mode {analysis['dominant_mode'][0]['coordinate']}")
        measured_all = []
        settle_s = args.settle_s if args.settle_s is not None else (
            stability.FLOQUET_SETTLE_S + analysis["settle_strides"] * 2 * config.controller.step_time_s)
        for seed in range(args.seeds):
            experiment = stability.StrideExperiment(num_runs=args.runs, speed=speed, num_strides=args.strides,
                                                    seed=seed, settle_s=settle_s)
            data = stability.record_strides(theta, config, experiment, model, args.threads)
            fit, measured = stability.fit_stride_map(data), stability.decay_factor(data)["factor_per_stride"]
            measured_all.append(measured)
            row = {"speed": speed, "seed": seed, "settle_s": settle_s, "largest_multiplier": largest, "measured_decay": measured,
                   "pushes_fit_max_abs": fit["max_abs"], "difference": abs(measured - largest),
                   "falls": int(np.isnan(data.pushed).any(axis=(1, 2)).sum())}
            rows.append(row)
            print(f"  seed {seed}: measured decay {measured:.3f} per stride (|diff| {row['difference']:.3f}), "
                  f"stride map fitted to the pushes {fit['max_abs']:.3f}, falls {row['falls']}")
        print(f"  median measured {statistics.median(measured_all):.3f}, largest |diff| "
              f"{max(abs(m - largest) for m in measured_all):.3f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
