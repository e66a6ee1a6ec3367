"""`python -m hzd_mjx.train`: train the HZD walking policy with Evolution Strategies.

    python -m hzd_mjx.train                                      # default preset (recipe on a CPU), best backend
    python -m hzd_mjx.train --config configs/smoke.yaml --run-dir runs/smoke
    python -m hzd_mjx.train --config paper es.sigma=0.05 train.num_generations=500
    python -m hzd_mjx.train --config recipe --seed 3               # stages and gates (configs/recipe.yaml)
    python -m hzd_mjx.train --run-dir runs/smoke --resume        # continue exactly where it stopped
    python -m hzd_mjx.train --config smoke --run-dir runs/smoke --resume   # the same: --config must match config.yaml
    python -m hzd_mjx.train --config cpu --coordinator 10.0.0.1:1234 --num-processes 2 --process-id 0

Overrides are KEY=VALUE with dotted keys of the config (configs/*.yaml show them). Ctrl-C (or SIGTERM)
finishes the current generation and saves a checkpoint. Metrics go to RUN_DIR/metrics.jsonl and
RUN_DIR/tensorboard; checkpoints to RUN_DIR/gen_NNNNNN/; the resolved config to RUN_DIR/config.yaml.
With train.stages the run moves through its stages (a line at each change); with train.gate_every the
paper's gate suite runs on checkpoints beside the training (RUN_DIR/gates.jsonl, the best in RUN_DIR/best/).
Exit status: 0 done, 1 training failed, 2 bad input (options, config, checkpoints), 130 aborted; errors are one line.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

from hzd_mjx import config as config_lib
from hzd_mjx import compile_cache, lost_process, rundir, usage

DEFAULT_CPU_PRESET = "recipe"  # configs/recipe.yaml: stages and gates, ends at the first passing checkpoint
DEFAULT_GPU_PRESET = "gpu"
HELP_EXAMPLES = (
    "python -m hzd_mjx.train --config smoke --run-dir runs/smoke   # a first run: a few minutes on a CPU",
    "python -m hzd_mjx.train --run-dir runs/smoke --resume         # continue exactly where it stopped",
    "python -m hzd_mjx.train --seed 1 --run-dir runs/recipe-s1     # the run behind checkpoints/cassie_walk",
)


def build_parser() -> argparse.ArgumentParser:
    parser = usage.ArgumentParser(prog="python -m hzd_mjx.train", description=__doc__.splitlines()[0],
                                  formatter_class=argparse.RawDescriptionHelpFormatter,
                                  epilog=usage.help_epilog(HELP_EXAMPLES, __doc__.split("\n\n", 2)[2]))
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. es.sigma=0.05")
    parser.add_argument("--config", help="a YAML file or a preset name in configs/ (default: recipe, or gpu on a GPU)")
    parser.add_argument("--run-dir", help="where checkpoints and metrics go (default: runs/<preset>-<time>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its newest valid checkpoint")
    parser.add_argument("--backend", choices=("auto", "native", "mjx"), help="physics backend (overrides train.backend)")
    parser.add_argument("--seed", type=int, metavar="N", help="the run's PRNG seed (overrides train.seed; default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (one line per generation instead)")
    group = parser.add_argument_group("several processes or machines (JAX distributed runtime, gloo on CPU)")
    group.add_argument("--coordinator", help="HOST:PORT of process 0")
    group.add_argument("--num-processes", type=int, default=1)
    group.add_argument("--process-id", type=int, default=0)
    return parser


def _default_preset() -> str:
    import jax

    return DEFAULT_GPU_PRESET if jax.default_backend() in ("gpu", "cuda", "rocm") else DEFAULT_CPU_PRESET


def check_distributed(args: argparse.Namespace) -> None:
    """Raises UsageError unless --coordinator is HOST:PORT (port 1..65535) and the process numbers fit it."""
    if not args.coordinator:
        if args.num_processes != 1 or args.process_id != 0:
            raise usage.UsageError("--num-processes and --process-id need --coordinator HOST:PORT")
        return
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise usage.UsageError(f"--coordinator: expected HOST:PORT with a port in 1..65535, got {args.coordinator!r}")
    if args.num_processes < 1 or not 0 <= args.process_id < args.num_processes:
        raise usage.UsageError(f"--process-id: must be in 0..{args.num_processes - 1} (--num-processes {args.num_processes}), "
                               f"got {args.process_id}")


def _differing_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two `config.to_dict` trees."""
    keys = []
    for name, value in a.items():
        key = f"{prefix}{name}"
        if isinstance(value, dict):
            keys += _differing_keys(value, b[name], f"{key}.")
        elif value != b[name]:
            keys.append(key)
    return keys


def resolve_config(args: argparse.Namespace) -> tuple[config_lib.Config, pathlib.Path]:
    """The run's config and run directory, validated before anything is compiled.

    With --resume: the run's saved config.yaml plus the overrides; a --config as well must resolve to the same.
    A run killed before it wrote config.yaml is started afresh from --config (with --resume, nothing to resume).
    """
    overrides = list(args.overrides)
    if args.backend:
        overrides.append(f"train.backend={args.backend}")
    if args.seed is not None:
        overrides.append(f"train.seed={args.seed}")
    if args.resume:
        if not args.run_dir:
            raise config_lib.ConfigError("config: --resume needs --run-dir DIR")
        run_dir = pathlib.Path(args.run_dir)
        saved = run_dir / "config.yaml"
        if not saved.exists() and not args.config:
            raise config_lib.ConfigError(f"config: --resume: {saved} not found (is {run_dir} a run directory?)")
    if args.resume and saved.exists():
        config = config_lib.load_saved_config(saved, overrides)
        if args.config:
            differing = _differing_keys(config_lib.to_dict(config_lib.load_config(args.config, overrides)),
                                        config_lib.to_dict(config))
            if differing:
                raise config_lib.ConfigError(f"config: --resume: --config {args.config} differs from {saved} in "
                                             f"{', '.join(differing)}; leave --config out to resume with the saved config")
        return config, run_dir
    preset = args.config or _default_preset()
    config = config_lib.load_config(preset, overrides)
    if args.run_dir:
        run_dir = pathlib.Path(args.run_dir)
    else:
        run_dir = pathlib.Path("runs") / f"{pathlib.Path(preset).stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    return config, run_dir


def check_run_dir(run_dir: pathlib.Path, resume: bool, writer: bool) -> list[int]:
    """Whether run_dir may be used as asked; returns its checkpoints' generations (complete, not verified).

    A fresh start needs a directory that holds no run (`rundir.check_fresh`). A resume continues from the newest
    checkpoint. With none, it refuses a directory that holds a finished or damaged run's records (gates.jsonl,
    best/, a damaged checkpoint), and starts the run again at generation 0 where it died before its first
    checkpoint (config.yaml, and metrics.jsonl, which is set aside: `rundir.set_aside_unsaved_metrics`). Before a
    resume appends to metrics.jsonl and gates.jsonl, their torn last lines are removed, which it says
    (`rundir.check_records`). Only the writing process (process 0) checks.
    """
    from hzd_mjx.checkpoint import CheckpointManager

    complete = CheckpointManager(run_dir).generations()  # a temporary left by a killed write is no checkpoint
    if not writer:
        return complete
    if not resume:
        rundir.check_fresh(run_dir)
    elif not complete:
        records = [name for name in rundir.run_contents(run_dir) if name not in (rundir.CONFIG_FILE, rundir.METRICS_FILE)]
        if records:
            hint = (f"; train.init_params={run_dir / rundir.BEST_DIR} starts one from its best policy"
                    if (run_dir / rundir.BEST_DIR).is_dir() else "")
            raise rundir.RunDirError(f"--resume: {run_dir} holds no checkpoint to continue from, only a run's records "
                                     f"({', '.join(records)}), left as they are: start a new run in another --run-dir{hint}")
        moved = rundir.set_aside_unsaved_metrics(run_dir)
        print(f"--resume: no generation of {run_dir} was saved yet: starting at generation 0"
              + (f" ({moved})" if moved else ""))
    else:
        for message in rundir.check_records(run_dir):
            print(f"--resume: {message}")
    usage.check_writable_dir(run_dir, "--run-dir")
    return complete


def main(argv: list[str] | None = None) -> int:
    """Runs the command; returns its exit status. In a multi-process run a failing process ends at once
    (`os._exit`, after flushing): JAX's shutdown barrier would wait for processes that no longer answer."""
    status = _main(argv)
    if status != 0 and _joined_several_processes():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _joined_several_processes() -> bool:
    jax = sys.modules.get("jax")
    return jax is not None and jax.distributed.is_initialized()


def _main(argv: list[str] | None) -> int:
    compile_cache.configure()  # before JAX is first imported (`hzd_mjx.checkpoint` imports it)
    from hzd_mjx.checkpoint import CheckpointError

    try:
        args = build_parser().parse_args(argv)
        check_distributed(args)
        if args.coordinator:
            from hzd_mjx.es import distributed

            lost_process.guard_stderr(args.num_processes, args.process_id)
            distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        config, run_dir = resolve_config(args)
        complete = check_run_dir(run_dir, bool(args.resume), writer=args.process_id == 0)
        from hzd_mjx.backends import resolve_backend

        backend = resolve_backend(config.train.backend)
        from hzd_mjx.trainer import Trainer

        print(f"hzd_mjx.train: backend {backend}, population {config.es.population_size}, "
              f"{config.train.num_generations} generations, run dir {run_dir}")
        trainer = Trainer(config, run_dir, resume=bool(args.resume and complete),
                          log_fn=_line_logger if args.no_progress else None)
    except (usage.UsageError, config_lib.ConfigError, CheckpointError, rundir.RunDirError) as error:
        print(f"error: {error}", file=sys.stderr)
        return usage.EXIT_USAGE
    except KeyboardInterrupt:
        print("aborted", file=sys.stderr)
        return 130
    try:
        records = trainer.run(progress=not args.no_progress)
    except lost_process.LostProcess as error:
        print(error, file=sys.stderr)
        return usage.EXIT_FAILURE
    except (CheckpointError, OSError) as error:
        print(f"error: training failed: {error}", file=sys.stderr)
        return usage.EXIT_FAILURE
    except KeyboardInterrupt:
        print("aborted", file=sys.stderr)
        return 130
    if records:
        last = records[-1]
        print(f"done: generation {last['generation']}, mean return {last['mean_return']:.2f}, "
              f"best {last['best_fitness']:.2f}; checkpoints in {run_dir}")
    return 0


def _line_logger(record: dict) -> None:
    extra = f"  stage {record['stage_index'] + 1}" if "stage_index" in record else ""
    extra += f"  gate: {record['gate']}" if "gate" in record else ""
    print(f"gen {record['generation']:5d}  mean {record['mean_return']:9.2f}  best {record['best_fitness']:9.2f}  "
          f"len {record['mean_episode_s']:6.2f} s  {record['samples_per_s']:9.0f} samples/s{extra}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
