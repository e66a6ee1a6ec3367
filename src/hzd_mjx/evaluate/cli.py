"""`python -m hzd_mjx.evaluate`: the paper's Section IV as one command.

    python -m hzd_mjx.evaluate --checkpoint PATH --out DIR [--scenario FILE_OR_NAME ...]
        [--skip NAME ...] [--quick] [--model-xml FILE] [--video] [--jobs N] [--tick numba|jax]
        [--randomize N [--randomize-seed S]]

With no --scenario, runs every built-in scenario (`--list` shows them) and the analyses
push_search (largest survivable push, 4 directions), limit_cycle (Fig. 10 and the symmetry measure,
from the fixed_speed run) and floquet (multipliers of the step-to-step return map). --scenario
takes built-in names, scenario JSON files (format: `hzd_mjx.evaluate.scenarios`) and analysis
names, and the group name extended_commands (turning and speeds beyond the trained range, outside the
paper's suite and the default run); --skip leaves names out; --quick skips push_search and floquet, the slow parts.
--randomize N also runs each selected scenario on N randomized models (link masses, a pelvis payload,
floor friction, joint damping, motor strength), each run with its own control latency and observation noise
(`evaluate.robustness.EVAL_RANDOMIZE`), drawn from --randomize-seed, on the numba tick: report.json's
"randomized" section and randomized/<scenario>.png.
Evaluation always runs at the paper's rates (physics 0.0005 s, control 0.001 s) on the full
collision model, in batches, by default on the numba kernel that trains (--tick jax: the JAX
reference tick; it has no floquet analysis). Exit status: 0 done, 1 some task failed (see report.json "errors"),
2 bad input.

This module imports neither MuJoCo nor JAX at import time: the OpenGL backend (MUJOCO_GL) must be
settled before mujoco is first imported.
"""

from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys

from hzd_mjx import compile_cache
from hzd_mjx.evaluate import scenarios as scenarios_lib
from hzd_mjx.usage import ArgumentParser, UsageError, check_writable_dir, help_epilog

ANALYSES, SLOW_ANALYSES = scenarios_lib.ANALYSES, scenarios_lib.SLOW_ANALYSES
HELP_EXAMPLES = (
    "python -m hzd_mjx.evaluate --list                                   # what the suite holds",
    "python -m hzd_mjx.evaluate --checkpoint checkpoints/cassie_walk --out eval/cassie_walk --quick",
    "python -m hzd_mjx.evaluate --checkpoint checkpoints/cassie_walk --out eval/fixed --scenario fixed_speed --video",
)
RESERVED_NAMES = ("report", "limit_cycles", "floquet", "push_search", "eval_config")  # analysis outputs


def build_parser() -> argparse.ArgumentParser:
    """The command line's options."""
    parser = ArgumentParser(prog="python -m hzd_mjx.evaluate", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(HELP_EXAMPLES))
    parser.add_argument("--checkpoint", help="a checkpoint or a training run directory (required)")
    parser.add_argument("--out", help="output directory (created if missing; required)")
    parser.add_argument("--scenario", nargs="+", action="extend", metavar="FILE_OR_NAME",
                        help="scenario files, built-in scenario names or analysis names (default: everything)")
    parser.add_argument("--skip", nargs="+", action="extend", default=[], metavar="NAME",
                        help="scenario or analysis names to leave out")
    parser.add_argument("--quick", action="store_true", help="skip the slow analyses: push_search and floquet")
    parser.add_argument("--model-xml", metavar="FILE",
                        help="evaluate on this Cassie MJCF (Agility's names) instead of the project's full model")
    parser.add_argument("--video", action="store_true", help="also render one MP4 per scenario (MUJOCO_GL=egl)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="numba tick: threads of the batches (default: all cores)")
    parser.add_argument("--tick", choices=("numba", "jax"), default="numba",
                        help="the controller's implementation: numba, the kernel that trains (default), "
                             "or jax, the reference (no floquet analysis)")
    parser.add_argument("--randomize", type=int, default=0, metavar="N",
                        help="also run each selected scenario on N randomized models (numba tick; default 0: none)")
    parser.add_argument("--randomize-seed", type=int, default=0, metavar="S",
                        help="seed of the randomized models (default 0)")
    parser.add_argument("--push-probes", type=int, default=4,
                        help="forces probed per direction and round of the push search (default 4)")
    parser.add_argument("--csv-hz", type=float, default=200.0, help="CSV sample rate, >= 100 (default 200)")
    parser.add_argument("--push-max-N", type=float, default=300.0, help="upper end of the push search (default 300)")
    parser.add_argument("--push-tol-N", type=float, default=1.0, help="push search resolution (default 1)")
    parser.add_argument("--floquet-eps", type=float, default=2e-3,
                        help="finite-difference step of the stride map (rad, m; x10 for velocities; default 2e-3)")
    parser.add_argument("--resume", action="store_true",
                        help="complete an interrupted evaluation in --out: keep the tasks its report.json finished")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--list", action="store_true", help="list the built-in scenarios and analyses, then exit")
    return parser


def check_args(args: argparse.Namespace) -> None:
    """Value checks that need no files. Every number must be finite (an infinite push range never narrows,
    a NaN tolerance compares false everywhere)."""
    for flag, value in (("--csv-hz", args.csv_hz), ("--push-max-N", args.push_max_N), ("--push-tol-N", args.push_tol_N),
                        ("--floquet-eps", args.floquet_eps)):
        if not math.isfinite(value):
            raise UsageError(f"{flag}: must be a finite number, got {value:g}")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs: must be >= 1, got {args.jobs}")
    if args.randomize < 0:
        raise UsageError(f"--randomize: must be >= 0 models, got {args.randomize}")
    if args.randomize and args.tick != "numba":
        raise UsageError("--randomize: needs --tick numba (the jax tick steps one model for every simulation)")
    if not 0 <= args.randomize_seed < 2**63:
        raise UsageError(f"--randomize-seed: must be in [0, 2^63), got {args.randomize_seed}")
    if args.push_probes < 1:
        raise UsageError(f"--push-probes: must be >= 1, got {args.push_probes}")
    if args.csv_hz < 100:
        raise UsageError(f"--csv-hz: must be >= 100, got {args.csv_hz:g}")
    if args.push_max_N <= 0:
        raise UsageError(f"--push-max-N: must be > 0, got {args.push_max_N:g}")
    if not 0 < args.push_tol_N < args.push_max_N:
        raise UsageError(f"--push-tol-N: must be in (0, --push-max-N = {args.push_max_N:g}), got {args.push_tol_N:g}")
    if args.floquet_eps <= 0:
        raise UsageError(f"--floquet-eps: must be > 0, got {args.floquet_eps:g}")


def resolve_plan(names: list[str] | None, skip: list[str], quick: bool) -> tuple[list[scenarios_lib.Scenario], set[str]]:
    """(scenarios, analyses) to run. Raises ScenarioError or UsageError."""
    builtin = scenarios_lib.builtin_scenarios()
    if names is None:
        selected, analyses = list(builtin.values()), set(ANALYSES)
    else:
        selected, analyses = [], set()
        for item in names:
            if item in ANALYSES:
                analyses.add(item)
            elif item == scenarios_lib.EXTENDED_GROUP:
                selected.extend(scenarios_lib.extended_scenarios().values())
            else:
                selected.append(scenarios_lib.load_scenario(item))
    seen: set[str] = set()
    for scenario in selected:
        if scenario.name in seen:
            raise UsageError(f"--scenario: two scenarios are named '{scenario.name}' (their outputs would collide)")
        if scenario.name in RESERVED_NAMES:
            raise UsageError(f"--scenario: the name '{scenario.name}' is reserved for an analysis output; rename the scenario")
        seen.add(scenario.name)
    known = seen | set(ANALYSES)
    for item in skip:
        if item not in known:
            raise UsageError(f"--skip: '{item}' is neither a selected scenario nor an analysis ({', '.join(ANALYSES)})")
    leave_out = set(skip) | (set(SLOW_ANALYSES) if quick else set())
    selected = [s for s in selected if s.name not in leave_out]
    analyses -= leave_out
    if not selected and not analyses:
        raise UsageError("nothing left to run after --skip/--quick")
    return selected, analyses


def settle_gl(video: bool) -> tuple[bool, str | None]:
    """Chooses MUJOCO_GL before mujoco is imported: egl when rendering (unless set), else no GL.
    Returns (render videos?, the reason when they cannot be rendered)."""
    if not video:
        os.environ.setdefault("MUJOCO_GL", "disable")
        return False, None
    os.environ.setdefault("MUJOCO_GL", "egl")
    from hzd_mjx.evaluate.video import probe_backend

    reason = probe_backend()
    if reason is not None:
        os.environ["MUJOCO_GL"] = "disable"  # a broken backend would make `import mujoco` fail
        return False, reason
    return True, None


def _check_model_xml(path: str) -> None:
    import mujoco

    from hzd_mjx.robot import names

    if not pathlib.Path(path).is_file():
        raise UsageError(f"--model-xml: no such file: {path}")
    try:
        model = mujoco.MjModel.from_xml_path(path)
    except ValueError as error:
        raise UsageError(f"--model-xml {path}: MuJoCo cannot load it: {' '.join(str(error).split())}") from None
    try:
        names.make_layout(model)
    except KeyError as error:
        raise UsageError(f"--model-xml {path}: {error.args[0]}") from None
    from hzd_mjx.evaluate.suite import load_model

    try:  # the evaluation adds the PD servos to the user's model: check now that they build, not per task
        load_model(path, scenarios_lib.PAPER_PHYSICS_DT_S)
    except Exception as error:  # noqa: BLE001 -- any failure to build them is bad input, said in one line
        reason = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
        reason = " ".join(str(reason).split()) or error.__class__.__name__
        raise UsageError(f"--model-xml {path}: cannot add the PD servos: {reason}") from None


def load_checkpoint(path: str):
    """(theta, config, metadata) via hzd_mjx.checkpoint; UsageError with one line on failure."""
    from hzd_mjx import config as config_lib

    try:
        from hzd_mjx.checkpoint import load_params
    except ImportError as error:
        raise UsageError(f"--checkpoint: hzd_mjx.checkpoint is not available ({error})") from None
    try:
        theta, config_dict, metadata = load_params(path)
    except Exception as error:  # noqa: BLE001 -- any failure to read it is bad input, said in one line
        reason = " ".join(str(error).split()).removeprefix("checkpoint: ") or error.__class__.__name__
        raise UsageError(f"--checkpoint {path}: cannot load: {reason}") from None
    try:
        config = config_lib.from_dict(config_dict)
    except config_lib.ConfigError as error:
        raise UsageError(f"--checkpoint {path}: its saved config is invalid: {error}") from None
    return theta, config, metadata


def _previous_report(out: pathlib.Path, checkpoint: str) -> dict | None:
    """The report.json an interrupted run left in out (None if there is none); UsageError if it is not
    readable or belongs to another checkpoint."""
    import json

    path = out / "report.json"
    if not path.exists():
        return None
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise UsageError(f"--resume: cannot read {path}: {' '.join(str(error).split())}") from None
    if not isinstance(report, dict) or report.get("checkpoint") != str(checkpoint):
        found = report.get("checkpoint") if isinstance(report, dict) else None
        raise UsageError(f"--resume: {path} is the report of checkpoint {found!r}, not {checkpoint!r}")
    return report


def _list_builtins() -> None:
    extended = scenarios_lib.extended_scenarios()
    for name, scenario in {**scenarios_lib.builtin_scenarios(), **extended}.items():
        if name == next(iter(extended)):
            print(f"{scenarios_lib.EXTENDED_GROUP} (not in the default run; --scenario {scenarios_lib.EXTENDED_GROUP}):")
        commands = ", ".join(f"t={c.t:g}: ({c.vx:+.1f}, {c.vy:+.1f}" + (f", yaw {c.yaw_rate:+.1f} rad/s)" if c.yaw_rate else ")")
                             for c in scenario.commands)
        pushes = "".join(f"; push {list(p.force_N)} N at {p.t:g} s for {p.duration_s:g} s" for p in scenario.pushes)
        print(f"{name:28s} {scenario.duration_s:5.1f} s  cmd {commands}{pushes}")
    print("analyses: " + ", ".join(ANALYSES) + f" (--quick skips {', '.join(SLOW_ANALYSES)})")


def _check_inputs(args: argparse.Namespace) -> tuple[list[scenarios_lib.Scenario], set[str]]:
    """The plan (scenarios, analyses) of valid arguments, with the checkpoint and --out checked; raises
    UsageError or ScenarioError."""
    check_args(args)
    if not args.checkpoint:
        raise UsageError("--checkpoint PATH is required (see --help)")
    if not args.out:
        raise UsageError("--out DIR is required (see --help)")
    selected, analyses = resolve_plan(args.scenario, args.skip, args.quick)
    if "floquet" in analyses and args.tick != "numba":
        raise UsageError("--tick jax: the floquet analysis needs --tick numba (leave it out with --skip floquet or --quick)")
    if not pathlib.Path(args.checkpoint).exists():
        raise UsageError(f"--checkpoint: no such file or directory: {args.checkpoint}")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: exists and is not a directory: {out}")
    check_writable_dir(out, "--out")
    return selected, analyses


def _header(args: argparse.Namespace, config, metadata: dict, analyses: set[str], video_problem: str | None) -> dict:
    """report.json's entries before the results: the checkpoint, its metadata, how the evaluation ran."""
    from hzd_mjx.evaluate import robustness

    return {
        "checkpoint": str(args.checkpoint),
        "metadata": metadata,
        "eval": {"physics_dt_s": config.env.physics_dt_s, "control_dt_s": config.env.control_dt_s,
                 "model": args.model_xml or "hzd_mjx.robot.cassie.make_model('full')", "csv_hz": args.csv_hz,
                 "tick": args.tick,
                 "randomize": ({"num_models": args.randomize, "seed": args.randomize_seed,
                                "ranges": robustness.ranges_json()} if args.randomize else None)},
        "analyses": sorted(analyses),
        "skipped": sorted((set(args.skip) | (set(SLOW_ANALYSES) if args.quick else set())) & set(ANALYSES)),
        "video_problem": video_problem,
    }


def _run(args: argparse.Namespace, plan: tuple[list, set[str]], loaded: tuple, previous: dict | None,
         video: tuple[bool, str | None]) -> int:
    """Runs the checked plan and writes --out: 0 done, 1 some task failed."""
    import numpy as np

    from hzd_mjx import config as config_lib
    from hzd_mjx.evaluate import suite

    (selected, analyses), (theta, config, metadata), out = plan, loaded, pathlib.Path(args.out)
    config = suite.eval_config(config)
    out.mkdir(parents=True, exist_ok=True)
    config_lib.save_config(config, out / "eval_config.yaml")
    model_xml = str(pathlib.Path(args.model_xml).resolve()) if args.model_xml else None
    context = suite.EvalContext(theta=np.asarray(theta), config=config, out_dir=str(out), model_xml=model_xml,
                                csv_hz=args.csv_hz, video=video[0], tick=args.tick,
                                num_threads=(args.jobs or 0) if args.tick == "numba" else 0, push_probes=args.push_probes)
    settings = suite.EvalSettings(model_xml=model_xml, push_high_N=args.push_max_N, push_tol_N=args.push_tol_N,
                                  push_probes=args.push_probes, floquet_eps=args.floquet_eps)
    tasks = suite.plan_tasks(selected, analyses, settings, args.randomize, args.randomize_seed)
    done = suite.reusable_results(tasks, suite.finished_results(previous)) if previous else None
    if done:
        print(f"evaluate: --resume keeps {len(done)} finished task(s) of {out / 'report.json'}", file=sys.stderr)
    header = _header(args, config, metadata, analyses, video[1])
    report = suite.run_suite(context, tasks, header, progress=not args.no_progress, done=done)
    print(f"evaluate: wrote {out / 'report.json'}", file=sys.stderr)
    return 1 if report["errors"] else 0


def main(argv: list[str] | None = None) -> int:
    """`python -m hzd_mjx.evaluate`: 0 done, 1 some task failed, 2 bad input (one line on stderr)."""
    compile_cache.configure()  # before JAX is first imported
    try:
        args = build_parser().parse_args(argv)
        if args.list:
            _list_builtins()
            return 0
        plan = _check_inputs(args)
        previous = _previous_report(pathlib.Path(args.out), args.checkpoint) if args.resume else None
        video = settle_gl(args.video)
        if video[1]:
            print(f"{video[1]}; continuing without video", file=sys.stderr)
        if args.model_xml:
            _check_model_xml(args.model_xml)
        loaded = load_checkpoint(args.checkpoint)
    except (UsageError, scenarios_lib.ScenarioError) as error:
        print(f"evaluate: error: {error}", file=sys.stderr)
        return 2
    return _run(args, plan, loaded, previous, video)
