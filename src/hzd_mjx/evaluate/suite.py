"""Runs an evaluation plan (scenarios, push search, limit cycles, Floquet analysis) and writes
report.json, one CSV and one figure per scenario, analysis figures and, optionally, videos.

The plan runs in batches (`batches`), on the tick the context names (`EvalContext.tick`: the numba kernel
that trains, the default, or the JAX reference): every scenario of one physics step in one batch, the push
searches of all directions together with several probes a round, the Floquet analysis's perturbed strides
in one batch (numba tick only), the scenarios on randomized models (`RandomizedTask`, `robustness`; numba
tick only) in batches of one simulation per (scenario, model). Every simulation goes through
`hzd_mjx.evaluate.runner`. `out_dir` None writes no files: `evaluate` returns the report.

The plan's context and task types, `task_key` and `plan_tasks` are `hzd_mjx.evaluate.plan`'s; the report's
assembly and serialisation (`build_report`, `finished_results`) `hzd_mjx.evaluate.report`'s. Both are
re-exported here.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time
import traceback
from collections.abc import Callable

import numpy as np

from hzd_mjx import config as config_lib
from hzd_mjx.evaluate import metrics, plots, robustness, scenarios
# `NAME as NAME` (here and below): re-exported for `suite.NAME`, not used in this module.
from hzd_mjx.evaluate.plan import (
    LIMIT_CYCLE_SCENARIO as LIMIT_CYCLE_SCENARIO,
    PUSH_SEARCH_SPEED,
    EvalContext,
    EvalSettings,
    FloquetTask,
    PushSearchTask,
    RandomizedTask,
    ScenarioTask,
    plan_tasks,
    task_key,
)
from hzd_mjx.evaluate.push_search import max_survivable_forces
from hzd_mjx.evaluate.report import build_report, describe_result, write_atomic, finished_results as finished_results
from hzd_mjx.evaluate.scenarios import PAPER_CONTROL_DT_S, PAPER_PHYSICS_DT_S, Scenario
from hzd_mjx.evaluate.schema import FloquetEntry, ScenarioEntry
from hzd_mjx.evaluate.trajectory import Trajectory, write_csv

ANALYSES, SLOW_ANALYSES = scenarios.ANALYSES, scenarios.SLOW_ANALYSES
LIMIT_CYCLE_SETTLE_S = 10.0  # transient left out of the limit cycles and the symmetry measure


EVAL_SOLVER_ITERATIONS = 50


def eval_config(config: config_lib.Config, physics_dt_s: float = PAPER_PHYSICS_DT_S) -> config_lib.Config:
    """The training config at the paper's rates (physics `physics_dt_s`, control 1 kHz) with the full
    collision model, whatever the training settings were, and deterministic: no initial-state noise,
    no random pushes, command changes or randomized models (scenarios, and `--randomize`, say what happens). The episode keeps its length
    in seconds; the Newton solver gets EVAL_SOLVER_ITERATIONS (it stops early once converged); the training
    run's stages and gates are dropped; everything else (termination limits, controller, policy) is kept."""
    substeps = int(round(PAPER_CONTROL_DT_S / physics_dt_s))
    episode_s = config.env.episode_steps * config.env.physics_dt_s
    episode_steps = substeps * max(1, int(round(episode_s / PAPER_CONTROL_DT_S)))
    env = dataclasses.replace(config.env, physics_dt_s=physics_dt_s, control_dt_s=PAPER_CONTROL_DT_S,
                              model_variant="full", episode_steps=episode_steps, init_joint_noise_rad=0.0,
                              init_height_noise_m=0.0, push_probability=0.0, command_resample_s=0.0,
                              command_zero_probability=0.0, command_edge_probability=0.0, command_time_jitter_s=0.0,
                              solver_iterations=EVAL_SOLVER_ITERATIONS, ls_iterations=EVAL_SOLVER_ITERATIONS,
                              randomize=config_lib.RandomizeConfig())
    # Evaluation does not train: a run's stages and gates (whose episode lengths are training's) go.
    train = dataclasses.replace(config.train, stages=(), gate_every=0, stop_when="never")
    result = dataclasses.replace(config, env=env, train=train)
    result.check()
    return result


def load_model(model_xml: str | None, physics_dt_s: float):
    """The user's MJCF at the evaluation timestep with the PD servos added, or None (the runner builds the full model)."""
    if model_xml is None:
        return None
    import mujoco

    from hzd_mjx.robot import cassie

    spec = mujoco.MjSpec.from_file(str(model_xml))
    spec.option.timestep = physics_dt_s
    return cassie.add_pd_actuators(spec).compile()


def _config_for(context: EvalContext, scenario: Scenario) -> config_lib.Config:
    if scenario.dt is None or scenario.dt == context.config.env.physics_dt_s:
        return context.config
    return eval_config(context.config, scenario.dt)


def summarize(scenario: Scenario, traj: Trajectory) -> ScenarioEntry:
    """The report entry of one run: fell, survived_s, per-step velocity tracking error."""
    return {
        "duration_s": scenario.duration_s,
        "fell": bool(np.any(traj.fell)),
        "survived_s": metrics.survived_s(traj, scenario.duration_s),
        "tracking_error": metrics.tracking_error(traj, scenario.tracking_window_s, scenario.duration_s),
        "num_steps": int(len(metrics.per_step_velocity(traj).t_start)),
    }


def _render(scenario: Scenario, traj: Trajectory, model, physics_dt_s: float, out: pathlib.Path) -> dict:
    """{'video': file name} or {'video': None, 'video_error': one line}; never raises."""
    from hzd_mjx.evaluate.video import RenderUnavailable, render_video

    if traj.qpos is None:
        return {"video": None, "video_error": "the simulation recorded no qpos"}
    if model is None:
        from hzd_mjx.robot.cassie import make_model

        model = make_model("full", timestep=physics_dt_s)
    try:
        path = render_video(model, traj.qpos, traj.rate_hz, out / f"{scenario.name}.mp4")
    except RenderUnavailable as error:
        return {"video": None, "video_error": str(error)}
    except Exception as error:  # noqa: BLE001 -- a failed video must not lose the run's scores
        return {"video": None, "video_error": f"video: {error.__class__.__name__}: {' '.join(str(error).split())}"}
    return {"video": path.name}


def score_scenario(context: EvalContext, task: ScenarioTask, traj: Trajectory, model=None) -> ScenarioEntry:
    """The report entry of one simulated scenario, and its files when context.out_dir is set: <name>.csv,
    <name>.png (and <name>.mp4, limit_cycles.png)."""
    scenario = task.scenario
    result = summarize(scenario, traj)
    out = pathlib.Path(context.out_dir) if context.out_dir is not None else None
    if out is not None:
        result["csv"] = write_csv(traj, out / f"{scenario.name}.csv", context.csv_hz).name
        result["figure"] = plots.plot_tracking(traj, out / f"{scenario.name}.png", scenario.name).name
        if context.video:
            result.update(_render(scenario, traj, model, _config_for(context, scenario).env.physics_dt_s, out))
    if task.limit_cycle:
        cycles = metrics.limit_cycle(traj, LIMIT_CYCLE_SETTLE_S)
        result["limit_cycle"] = {"scenario": scenario.name, "settle_s": LIMIT_CYCLE_SETTLE_S,
                                 "num_samples": int(len(next(iter(cycles.values()))["left"][0]))}
        if out is not None:
            title = f"limit cycles, {scenario.name}, t >= {LIMIT_CYCLE_SETTLE_S:g} s"
            result["limit_cycle"]["figure"] = plots.plot_limit_cycles(cycles, out / "limit_cycles.png", title).name
        result["symmetry"] = metrics.symmetry(traj, LIMIT_CYCLE_SETTLE_S)
    return result


def run_floquet(context: EvalContext, task: FloquetTask) -> FloquetEntry:
    """Floquet multipliers of the gait (`stability.analyze`: the full-state stride map at each of
    `stability.STRIDE_MAP_SPEEDS`, the step check at task.speed, the data-driven stride map beside it); writes
    floquet.png. The numba tick only: the map restarts the kernel from perturbed section states."""
    if context.tick != "numba":
        raise ValueError("the Floquet analysis runs on the numba tick (it restarts the kernel from section states)")
    from hzd_mjx.evaluate import stability

    model = load_model(context.model_xml, context.config.env.physics_dt_s)
    summary = stability.analyze(context.theta, context.config, model, task.speed, task.eps, context.num_threads)
    if context.out_dir is not None:
        summary["figure"] = plots.plot_multipliers(
            {key: entry["multipliers"] for key, entry in summary["speeds"].items() if entry.get("multipliers")},
            pathlib.Path(context.out_dir) / "floquet.png").name
    return summary


def run_push_searches(context: EvalContext, tasks: list[PushSearchTask]) -> dict[str, dict]:
    """The push searches of `tasks` together (`max_survivable_forces`): each round's probes of every
    direction are one batch (`runner.survives_batch`), `context.push_probes` per direction."""
    from hzd_mjx.evaluate import runner

    config = context.config
    model = load_model(context.model_xml, config.env.physics_dt_s)

    def survives(probes: list[tuple[int, float]]) -> np.ndarray:
        trials = [scenarios.push_search_scenario(tasks[i].direction, force, PUSH_SEARCH_SPEED) for i, force in probes]
        return runner.survives_batch(trials, context.theta, config, model, context.num_threads, context.tick)

    found = max_survivable_forces(survives, [(t.low_N, t.high_N, t.tol_N) for t in tasks], context.push_probes)
    return {task_key(task): result.to_json() for task, result in zip(tasks, found)}


def run_scenarios(context: EvalContext, tasks: list[ScenarioTask]) -> dict[str, dict]:
    """The scenarios of `tasks`, all of one physics step, as one batch (`runner.simulate_batch`) -> {task key:
    report entry} (`score_scenario`)."""
    from hzd_mjx.evaluate import runner

    config = _config_for(context, tasks[0].scenario)
    model = load_model(context.model_xml, config.env.physics_dt_s)
    trajectories = runner.simulate_batch([t.scenario for t in tasks], context.theta, config, model,
                                         record_qpos=context.video, num_threads=context.num_threads, tick=context.tick)
    return {task_key(t): score_scenario(context, t, traj, model) for t, traj in zip(tasks, trajectories)}


def batches(tasks: list) -> list[list]:
    """The tasks in the groups that run as one batch: the push searches, the Floquet analysis, the scenarios
    of each physics step (a scenario's `dt` is its model's timestep), and the randomized runs of each step."""
    searches = [t for t in tasks if isinstance(t, PushSearchTask)]
    groups = [searches] if searches else []
    groups += [[t] for t in tasks if isinstance(t, FloquetTask)]
    by_dt: dict = {}
    for task in tasks:
        if isinstance(task, (ScenarioTask, RandomizedTask)):
            by_dt.setdefault((type(task).__name__, task.scenario.dt), []).append(task)
    return groups + list(by_dt.values())


def run_batch(context: EvalContext, group: list) -> dict[str, dict]:
    """One group of `batches` -> {task key: result}; an exception becomes an error entry of every task of the
    group, {'error': one line}, the first with 'traceback' (printed, not reported)."""
    try:
        if isinstance(group[0], FloquetTask):
            return {task_key(group[0]): run_floquet(context, group[0])}
        if isinstance(group[0], PushSearchTask):
            return run_push_searches(context, group)
        if isinstance(group[0], RandomizedTask):
            config = _config_for(context, group[0].scenario)
            return robustness.run_randomized(context, group, config, load_model(context.model_xml,
                                                                                config.env.physics_dt_s))
        return run_scenarios(context, group)
    except Exception as error:  # noqa: BLE001 -- one broken batch must not lose the others' results
        entry = {"error": f"{error.__class__.__name__}: {' '.join(str(error).split())}"}
        keys = [task_key(t) for t in group]
        return {key: dict(entry, traceback=traceback.format_exc()) if i == 0 else dict(entry)
                for i, key in enumerate(keys)}


def run_tasks(context: EvalContext, tasks: list, progress: bool = True, quiet: bool = False,
              on_result: Callable[[str, dict], None] | None = None) -> dict[str, dict]:
    """Runs the tasks in batches (`batches`).

    Args:
      context: what every task needs.
      tasks: the plan's tasks (`plan_tasks`).
      progress: a progress bar on stderr.
      quiet: no line per finished task (nor a failed task's traceback) on stderr.
      on_result: called with (task key, result) as each task finishes.

    Returns:
      {task key: result}: the task's report entry, or {'error': one line}.
    """
    from tqdm import tqdm

    results: dict[str, dict] = {}
    with tqdm(total=len(tasks), desc="evaluate", unit="task", disable=not progress, file=sys.stderr) as bar:
        for group in batches(tasks):
            bar.set_postfix_str(f"{len(group)} x {task_key(group[0]).split('/')[0]}")
            for key, result in run_batch(context, group).items():
                trace = result.pop("traceback", None)
                if trace and not quiet:
                    bar.write(trace.rstrip(), file=sys.stderr)
                results[key] = result
                if on_result is not None:
                    on_result(key, result)
                bar.update(1)
                if not quiet:
                    bar.write(describe_result(key, result), file=sys.stderr)
    return results


def reusable_results(tasks: list, done: dict[str, dict]) -> dict[str, dict]:
    """The finished results (`finished_results`) that answer tasks of the plan, by task key: a randomized run's
    only for the same models (count and seed)."""
    def answers(task, result: dict) -> bool:
        return not isinstance(task, RandomizedTask) or (result.get("num_models"), result.get("seed")) == (
            task.num_models, task.seed)

    return {task_key(t): done[task_key(t)] for t in tasks if task_key(t) in done and answers(t, done[task_key(t)])}


def run_suite(context: EvalContext, tasks: list, header: dict | None = None, progress: bool = True,
              quiet: bool = False, done: dict[str, dict] | None = None) -> dict:
    """Runs the tasks and writes <out_dir>/report.json (and push_search.png); with out_dir None, writes nothing.
    While the suite runs, report.json holds what has finished so far (its `pending` lists the rest), rewritten
    atomically after every task.

    Args:
      context: what every task needs (out_dir among it).
      tasks: the plan's tasks (`plan_tasks`).
      header: the report's first entries (the checkpoint, how it was evaluated).
      progress, quiet: as `run_tasks`.
      done: results of tasks that need not run again (`finished_results` of an interrupted run's report).

    Returns:
      The report (`build_report`), with "run": the tick, the batches, the threads, the resumed tasks and the
      wall time.
    """
    start = time.perf_counter()
    out = pathlib.Path(context.out_dir) if context.out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    header = header or {}
    results = reusable_results(tasks, done or {})
    remaining = [task for task in tasks if task_key(task) not in results]

    def partial(key: str, result: dict) -> None:
        results[key] = result
        if out is not None:
            write_atomic(out / "report.json", json.dumps(build_report(results, tasks, header), indent=2,
                                                          allow_nan=False) + "\n")

    run_tasks(context, remaining, progress, quiet, on_result=partial)
    report = build_report(results, tasks, header)
    searches = {d: r for d, r in (report["push_search"] or {}).items() if "error" not in r}
    if searches and out is not None:
        report["push_search_figure"] = plots.plot_push_search(searches, out / "push_search.png").name
    sizes = {"scenarios": [len(g) for g in batches(remaining) if isinstance(g[0], ScenarioTask)],
             "push_search_per_round": context.push_probes * sum(isinstance(t, PushSearchTask) for t in remaining)}
    run = {"tick": context.tick, "batches": sizes, "threads": context.num_threads or "all"}
    run["resumed"] = sorted(set(results) - {task_key(t) for t in remaining})
    report["run"] = dict(run, wall_s=round(time.perf_counter() - start, 2))
    if out is not None:
        write_atomic(out / "report.json", json.dumps(report, indent=2, allow_nan=False) + "\n")
    return report


def evaluate(theta: np.ndarray, config: config_lib.Config, scenario_list: list[Scenario] | None = None,
             analyses: set[str] | None = None, out_dir: str | None = None, tick: str = "numba", num_threads: int = 0,
             randomize_models: int = 0, randomize_seed: int = 0, settings: EvalSettings = EvalSettings()) -> dict:
    """The evaluation of a policy as a report dict, silently, without files unless out_dir is given.

    Args:
      theta: (P,) the policy's parameters.
      config: the config it was trained with (any rates: `eval_config` sets the paper's).
      scenario_list: None runs every built-in scenario.
      analyses: a subset of scenarios.ANALYSES; None: all of them with the built-in scenarios, none with a list.
      out_dir: where report.json, the CSVs and figures go; None: no files.
      tick: runner.TICKS, "numba" (the kernel that trains) or "jax" (the reference; no Floquet analysis).
      num_threads: threads of the numba batches (0: all cores).
      randomize_models: > 0: each scenario of the list also on that many randomized models (`robustness`;
        numba tick), drawn from randomize_seed.
      settings: the model and the analyses' numbers (push search range, resolution, probes; Floquet step).

    Returns:
      What report.json would hold.
    """
    if scenario_list is None:
        scenario_list = list(scenarios.builtin_scenarios().values())
        analyses = set(ANALYSES) if analyses is None else set(analyses)
    analyses = set() if analyses is None else set(analyses)
    unknown = analyses - set(ANALYSES)
    if unknown:
        raise ValueError(f"evaluate: unknown analyses {sorted(unknown)}; known: {', '.join(ANALYSES)}")
    context = EvalContext(theta=np.asarray(theta, np.float32), config=eval_config(config), out_dir=out_dir,
                          model_xml=settings.model_xml, tick=tick, num_threads=num_threads,
                          push_probes=settings.push_probes)
    tasks = plan_tasks(scenario_list, analyses, settings, randomize_models, randomize_seed)
    return run_suite(context, tasks, header={"analyses": sorted(analyses)}, progress=False, quiet=True)
