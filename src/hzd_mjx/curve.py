"""`python -m hzd_mjx.curve`: the training curve of a run directory (or of several, in order) as a PNG.

    python -m hzd_mjx.curve runs/smoke                       # writes runs/smoke/training_curve.png
    python -m hzd_mjx.curve checkpoints/cassie_walk --out curve.png
    python -m hzd_mjx.curve runs/stage1 runs/stage2 --out curve.png   # stages of one training, end to end

Reads RUN_DIR/metrics.jsonl (one record per generation, written by `python -m hzd_mjx.train`) and
RUN_DIR/config.yaml (for the physics step, so that episode lengths are in seconds). With several run
directories (the stages of a training that warm-starts each from the previous one), the generations
continue from one to the next and a dashed line marks where each stage begins.
Exit status: 0 done, 1 writing the PNG failed, 2 bad input (options, run directories); errors are one line.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from hzd_mjx import config as config_lib
from hzd_mjx import usage
from hzd_mjx.rundir import CONFIG_FILE, METRICS_FILE, read_metrics

HELP_EXAMPLES = (
    "python -m hzd_mjx.curve checkpoints/cassie_walk --out curve.png   # the shipped policy's training",
    "python -m hzd_mjx.curve runs/smoke                                # writes runs/smoke/training_curve.png",
    "python -m hzd_mjx.curve runs/stage1 runs/stage2 --out curve.png   # stages of one training, end to end",
)


def _read_stage(run_dir: pathlib.Path) -> tuple[list[dict], float | None]:
    try:
        records = read_metrics(run_dir)
    except (ValueError, OSError) as error:  # a damaged or unreadable metrics.jsonl
        raise config_lib.ConfigError(f"curve: {error}") from None
    if not records:
        raise config_lib.ConfigError(f"curve: {run_dir / METRICS_FILE}: no metrics records (not a training run?)")
    dt = None
    if (run_dir / CONFIG_FILE).exists():
        dt = config_lib.load_config(str(run_dir / CONFIG_FILE)).env.physics_dt_s
    return records, dt


def main(argv: list[str] | None = None) -> int:
    parser = usage.ArgumentParser(prog="python -m hzd_mjx.curve", description=__doc__.splitlines()[0],
                                  formatter_class=argparse.RawDescriptionHelpFormatter,
                                  epilog=usage.help_epilog(HELP_EXAMPLES, __doc__.split("\n\n", 2)[2]))
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="training run directories (hold metrics.jsonl), in order")
    parser.add_argument("--out", help="the PNG to write (default: the last RUN_DIR/training_curve.png)")
    parser.add_argument("--title", default="", help="figure title")
    try:
        args = parser.parse_args(argv)
        run_dirs = [pathlib.Path(d) for d in args.run_dirs]
        stages = [_read_stage(d) for d in run_dirs]
        out = pathlib.Path(args.out) if args.out else run_dirs[-1] / "training_curve.png"
        usage.check_writable_file(out, "--out")
    except (usage.UsageError, config_lib.ConfigError) as error:
        print(f"error: {error}", file=sys.stderr)
        return usage.EXIT_USAGE
    from hzd_mjx.evaluate import plots

    records, dts, starts, offset = [], [], [], 0
    for (stage, dt), run_dir in zip(stages, run_dirs):
        starts.append((offset + stage[0]["generation"], run_dir.name))
        first = stage[0]["generation"] - 1
        records += [{**r, "generation": offset + r["generation"] - first} for r in stage]
        dts += [dt] * len(stage)
        offset = records[-1]["generation"]
    per_record_dt = None if any(dt is None for dt in dts) else dts
    try:
        plots.plot_training(records, out, physics_dt_s=per_record_dt, title=args.title,
                            stage_starts=starts if len(stages) > 1 else ())
    except OSError as error:
        print(f"error: --out: {error}", file=sys.stderr)
        return usage.EXIT_FAILURE
    what = f"{len(stages)} stages, " if len(stages) > 1 else ""
    print(f"{out}: {what}{len(records)} generations, last mean return {records[-1]['mean_return']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
