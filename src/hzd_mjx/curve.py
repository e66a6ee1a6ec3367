"""`python -m hzd_mjx.curve`: the training curve of a run directory as a PNG.

    python -m hzd_mjx.curve runs/smoke                       # writes runs/smoke/training_curve.png
    python -m hzd_mjx.curve checkpoints/cassie_walk --out curve.png

Reads RUN_DIR/metrics.jsonl (one record per generation, written by `python -m hzd_mjx.train`) and
RUN_DIR/config.yaml (for the physics step, so that episode lengths are in seconds).
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from hzd_mjx import config as config_lib
from hzd_mjx.trainer import CONFIG_FILE, METRICS_FILE, read_metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hzd_mjx.curve", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    parser.add_argument("run_dir", help="a training run directory (holds metrics.jsonl)")
    parser.add_argument("--out", help="the PNG to write (default: RUN_DIR/training_curve.png)")
    parser.add_argument("--title", default="", help="figure title")
    args = parser.parse_args(argv)
    run_dir = pathlib.Path(args.run_dir)
    try:
        records = read_metrics(run_dir)
        if not records:
            raise config_lib.ConfigError(f"curve: {run_dir / METRICS_FILE}: no metrics records (not a training run?)")
        dt = None
        if (run_dir / CONFIG_FILE).exists():
            dt = config_lib.load_config(str(run_dir / CONFIG_FILE)).env.physics_dt_s
    except config_lib.ConfigError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    from hzd_mjx.evaluate import plots

    out = pathlib.Path(args.out) if args.out else run_dir / "training_curve.png"
    plots.plot_training(records, out, physics_dt_s=dt, title=args.title)
    print(f"{out}: {len(records)} generations, last mean return {records[-1]['mean_return']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
