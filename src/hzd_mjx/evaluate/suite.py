"""Runs an evaluation plan (scenarios, push search, limit cycles, Floquet analysis) and writes
report.json, one CSV and one figure per scenario, analysis figures and, optionally, videos.

With the numba tick (`EvalContext.tick`, the default) the plan runs in batches on the kernel that trains:
every scenario of one physics step in one batch, the push searches of all directions together with
several probes a round, the Floquet map's perturbed strides in one batch, the scenarios on randomized models
(`RandomizedTask`, `robustness`) in batches of one simulation per (scenario, model). With the JAX tick every task is
a pure function of an `EvalContext` and the task, run in this process or in spawned worker processes alike.
The simulation comes from `hzd_mjx.evaluate.runner` unless the context names other functions (tests pass
synthetic ones; those run task by task). `out_dir` None writes no files: `evaluate` returns the report.

The plan's context and task types, `task_key` and `plan_tasks` are `hzd_mjx.evaluate.plan`'s; the report's
assembly and serialisation (`build_report`, `finished_results`) `hzd_mjx.evaluate.report`'s. Both are
re-exported here.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import multiprocessing
import pathlib
import sys
import time
import traceback
from collections.abc import Callable
from concurrent import futures

import numpy as np

from hzd_mjx import config as config_lib
from hzd_mjx.evaluate import metrics, plots, robustness, scenarios
from hzd_mjx.evaluate.floquet import floquet_multipliers
# `NAME as NAME` (here and below): re-exported for `suite.NAME`, not used in this module.
from hzd_mjx.evaluate.plan import (
    LIMIT_CYCLE_SCENARIO as LIMIT_CYCLE_SCENARIO,
    PUSH_SEARCH_SPEED,
    EvalContext,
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


def _simulate_fn(context: EvalContext) -> Callable:
    if context.simulate_fn is not None:
        return context.simulate_fn
    from hzd_mjx.evaluate.runner import simulate

    return functools.partial(simulate, tick=context.tick)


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


def summarize(scenario: Scenario, traj: Trajectory) -> dict:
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


def run_scenario(context: EvalContext, task: ScenarioTask) -> dict:
    """Simulates one scenario and writes <name>.csv, <name>.png (and <name>.mp4, limit_cycles.png)."""
    config = _config_for(context, task.scenario)
    model = load_model(context.model_xml, config.env.physics_dt_s)
    simulate = _simulate_fn(context)
    traj = simulate(task.scenario, context.theta, config, model=model, record_qpos=context.video)
    return score_scenario(context, task, traj, model)


def score_scenario(context: EvalContext, task: ScenarioTask, traj: Trajectory, model=None) -> dict:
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


def run_randomized(context: EvalContext, task: RandomizedTask) -> dict:
    """One scenario on its randomized models (`robustness.run_randomized`; the numba tick only)."""
    config = _config_for(context, task.scenario)
    return robustness.run_randomized(context, [task], config, load_model(context.model_xml, config.env.physics_dt_s))[
        task_key(task)]


def run_push_search(context: EvalContext, task: PushSearchTask) -> dict:
    """The push search in one direction at 0.5 m/s, one probe at a time (survive = no fall within 10 s), with
    the batched search's schedule (`max_survivable_forces`, context.push_probes a round)."""
    simulate = _simulate_fn(context)
    config = context.config
    model = load_model(context.model_xml, config.env.physics_dt_s)

    def survives(probes: list[tuple[int, float]]) -> list[bool]:
        return [not bool(np.any(simulate(scenarios.push_search_scenario(task.direction, force, PUSH_SEARCH_SPEED),
                                         context.theta, config, model=model).fell)) for _, force in probes]

    return max_survivable_forces(survives, [(task.low_N, task.high_N, task.tol_N)], context.push_probes)[0].to_json()


def run_floquet(context: EvalContext, task: FloquetTask) -> dict:
    """Floquet multipliers of the gait; writes floquet.png.

    On the numba tick: the full-state stride map (`section_map.gait_floquet`: Newton shooting, the chart on
    the constraint manifold) at each of STRIDE_MAP_SPEEDS, the step check (eps / 3, 3 eps) at task.speed,
    and the data-driven stride map beside it (`stride_map_check`). On the JAX tick (or with a
    make_return_map_fn): the pelvis-only map of `runner.make_return_map` at task.speed."""
    config = context.config
    model = load_model(context.model_xml, config.env.physics_dt_s)
    if context.make_return_map_fn is None and context.tick == "numba":
        return _run_full_state_floquet(context, task, model)
    if context.make_return_map_fn is not None:
        x_star, return_map_fn = context.make_return_map_fn(context.theta, config, model=model, speed=task.speed)
    else:
        from hzd_mjx.evaluate.runner import make_return_map

        x_star, return_map_fn = make_return_map(context.theta, config, model=model, speed=task.speed, tick=context.tick)
    result = floquet_multipliers(return_map_fn, np.asarray(x_star), task.eps, task.refine_iters)
    summary = result.to_json()
    if context.out_dir is not None:
        summary["figure"] = plots.plot_floquet(result, pathlib.Path(context.out_dir) / "floquet.png").name
    summary.update(method="pelvis", speed=task.speed, eps=task.eps)
    return summary


def _run_full_state_floquet(context: EvalContext, task: FloquetTask, model) -> dict:
    from hzd_mjx.evaluate import section_map

    speeds = {}
    for speed in sorted(set(STRIDE_MAP_SPEEDS) | {task.speed}):
        try:
            speeds[f"{speed:g}"] = section_map.gait_floquet(
                context.theta, context.config, model, speed, task.eps, num_threads=context.num_threads,
                check_steps=speed == task.speed)
        except Exception as error:  # noqa: BLE001 -- a gait that falls has no stride map; say why, keep the rest
            speeds[f"{speed:g}"] = {"speed": speed, "error": f"{error.__class__.__name__}: {' '.join(str(error).split())}"}
    main = speeds[f"{task.speed:g}"]
    summary = {"method": "full_state", "speed": task.speed, "eps": task.eps, "speeds": speeds,
               "floquet_max_abs": main.get("max_abs"), "stable": main.get("stable"),
               "multipliers": main.get("multipliers"), "fixed_point_residual": main.get("residual"),
               "data_driven": stride_map_check(context, model, settle_s={
                   key: FLOQUET_SETTLE_S + entry.get("settle_strides", 0) * 2 * context.config.controller.step_time_s
                   for key, entry in speeds.items()})}
    if context.out_dir is not None:
        summary["figure"] = plots.plot_multipliers(
            {key: entry["multipliers"] for key, entry in speeds.items() if entry.get("multipliers")},
            pathlib.Path(context.out_dir) / "floquet.png").name
    return summary


STRIDE_MAP_SPEEDS = (0.0, 0.5, 1.0)  # m/s, the data-driven stride map's commands


FLOQUET_SETTLE_S = 10.0  # s walked before the full-state map's section (`section_map.gait_floquet`'s default)


def stride_map_check(context: EvalContext, model=None, settle_s: dict[str, float] | None = None) -> dict:
    """The data-driven cross-check of the Floquet analysis (`decay`): at each of STRIDE_MAP_SPEEDS, 16
    small pushes (10-20 N, 0.1 s) in one numba batch, the least-squares stride map's dominant multipliers and
    the measured stride-by-stride decay of the pushes' deviation. settle_s[f"{speed:g}"]: when the pushes
    begin (s; default 6): where the gait has settled onto its cycle (a fit while it still settles is not
    the cycle's map), e.g. as long as the full-state map walked before its fixed point."""
    from hzd_mjx.evaluate import decay

    checks = {}
    for speed in STRIDE_MAP_SPEEDS:
        try:
            data = decay.record_strides(context.theta, context.config, speed=speed, model=model,
                                        settle_s=(settle_s or {}).get(f"{speed:g}", 6.0),
                                        num_threads=context.num_threads)
            fit, measured = decay.fit_stride_map(data), decay.decay_factor(data)
            checks[f"{speed:g}"] = dict(fit, measured_decay_per_stride=measured["factor_per_stride"],
                                        num_fell=int(np.isnan(data.pushed[:, -1, 0]).sum()))
        except Exception as error:  # noqa: BLE001 -- a gait that falls has no stride map; say why, keep the rest
            checks[f"{speed:g}"] = {"error": f"{error.__class__.__name__}: {' '.join(str(error).split())}"}
    return checks


def run_task(context: EvalContext, task) -> dict:
    """Runs one task; an exception becomes {'error': one line, 'traceback': text} (the traceback is
    printed, not reported)."""
    run = {ScenarioTask: run_scenario, PushSearchTask: run_push_search, FloquetTask: run_floquet,
           RandomizedTask: run_randomized}[type(task)]
    try:
        return run(context, task)
    except Exception as error:  # noqa: BLE001 -- one broken task must not lose the others' results
        return {"error": f"{error.__class__.__name__}: {error}", "traceback": traceback.format_exc()}


def batched(context: EvalContext) -> bool:
    """Whether the plan runs in batches on the numba kernel (the default), not task by task."""
    return context.tick == "numba" and context.simulate_fn is None


def _batches(tasks: list) -> list[list]:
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


def _run_batch(context: EvalContext, group: list) -> dict[str, dict]:
    """One group of `_batches` on the numba kernel -> {task key: result}; an exception becomes an error entry
    of every task of the group (as `run_task`'s)."""
    try:
        if isinstance(group[0], FloquetTask):
            return {task_key(group[0]): run_floquet(context, group[0])}
        if isinstance(group[0], PushSearchTask):
            return run_push_searches(context, group)
        from hzd_mjx.evaluate.runner import simulate_batch

        config = _config_for(context, group[0].scenario)
        model = load_model(context.model_xml, config.env.physics_dt_s)
        if isinstance(group[0], RandomizedTask):
            return robustness.run_randomized(context, group, config, model)
        trajectories = simulate_batch([t.scenario for t in group], context.theta, config, model,
                                      record_qpos=context.video, num_threads=context.num_threads)
        return {task_key(t): score_scenario(context, t, traj, model) for t, traj in zip(group, trajectories)}
    except Exception as error:  # noqa: BLE001 -- one broken batch must not lose the others' results
        entry = {"error": f"{error.__class__.__name__}: {' '.join(str(error).split())}"}
        keys = [task_key(t) for t in group]
        return {key: dict(entry, traceback=traceback.format_exc()) if i == 0 else dict(entry)
                for i, key in enumerate(keys)}


def run_push_searches(context: EvalContext, tasks: list[PushSearchTask]) -> dict[str, dict]:
    """The push searches of `tasks` together (`max_survivable_forces`): each round's probes of every
    direction are one batch on the numba kernel, `context.push_probes` per direction."""
    from hzd_mjx.evaluate.runner import survives_batch

    config = context.config
    model = load_model(context.model_xml, config.env.physics_dt_s)

    def survives(probes: list[tuple[int, float]]) -> np.ndarray:
        trials = [scenarios.push_search_scenario(tasks[i].direction, force, PUSH_SEARCH_SPEED) for i, force in probes]
        return survives_batch(trials, context.theta, config, model, context.num_threads)

    found = max_survivable_forces(survives, [(t.low_N, t.high_N, t.tol_N) for t in tasks], context.push_probes)
    return {task_key(task): result.to_json() for task, result in zip(tasks, found)}


def run_tasks(context: EvalContext, tasks: list, jobs: int = 1, progress: bool = True,
              quiet: bool = False, on_result: Callable[[str, dict], None] | None = None) -> dict[str, dict]:
    """Runs the tasks with a progress bar, in batches (`batched`), or else task by task (in `jobs` spawned
    processes when jobs > 1); a line per finished task goes to stderr unless quiet, and
    on_result(task key, result) is called as each finishes."""
    from tqdm import tqdm

    results: dict[str, dict] = {}
    with tqdm(total=len(tasks), desc="evaluate", unit="task", disable=not progress, file=sys.stderr) as bar:
        def finished(key: str, result: dict) -> None:
            trace = result.pop("traceback", None)
            if trace and not quiet:
                bar.write(trace.rstrip(), file=sys.stderr)
            results[key] = result
            if on_result is not None:
                on_result(key, result)
            bar.update(1)
            if not quiet:
                bar.write(describe_result(key, result), file=sys.stderr)

        if batched(context):
            for group in _batches(tasks):
                bar.set_postfix_str(f"{len(group)} x {task_key(group[0]).split('/')[0]}")
                for key, result in _run_batch(context, group).items():
                    finished(key, result)
        elif jobs <= 1:
            for task in tasks:
                bar.set_postfix_str(task_key(task))
                finished(task_key(task), run_task(context, task))
        else:
            spawn = multiprocessing.get_context("spawn")
            with futures.ProcessPoolExecutor(max_workers=jobs, mp_context=spawn) as pool:
                pending = {pool.submit(run_task, context, task): task_key(task) for task in tasks}
                for future in futures.as_completed(pending):
                    finished(pending[future], future.result())
    return results


def reusable_results(tasks: list, done: dict[str, dict]) -> dict[str, dict]:
    """The finished results (`finished_results`) that answer tasks of the plan, by task key: a randomized run's
    only for the same models (count and seed)."""
    def answers(task, result: dict) -> bool:
        return not isinstance(task, RandomizedTask) or (result.get("num_models"), result.get("seed")) == (
            task.num_models, task.seed)

    return {task_key(t): done[task_key(t)] for t in tasks if task_key(t) in done and answers(t, done[task_key(t)])}


def run_suite(context: EvalContext, tasks: list, jobs: int = 1, header: dict | None = None, progress: bool = True,
              quiet: bool = False, done: dict[str, dict] | None = None) -> dict:
    """Runs the tasks, writes <out_dir>/report.json (and push_search.png) and returns the report; with
    out_dir None, only returns it. The report's "run" entry says which tick ran, in which batches, and the
    wall time. done: results of tasks that need not run again (`finished_results` of an interrupted run's
    report). While the suite runs, report.json holds what has finished so far (its `pending` lists the rest),
    rewritten atomically after every task."""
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

    run_tasks(context, remaining, jobs, progress, quiet, on_result=partial)
    report = build_report(results, tasks, header)
    searches = {d: r for d, r in (report["push_search"] or {}).items() if "error" not in r}
    if searches and out is not None:
        report["push_search_figure"] = plots.plot_push_search(searches, out / "push_search.png").name
    if batched(context):
        batches = {"scenarios": [len(g) for g in _batches(remaining) if isinstance(g[0], ScenarioTask)],
                   "push_search_per_round": context.push_probes * sum(isinstance(t, PushSearchTask) for t in remaining)}
        run = {"tick": "numba", "batches": batches, "threads": context.num_threads or "all"}
    else:
        run = {"tick": context.tick if context.simulate_fn is None else "custom", "jobs": jobs}
    run["resumed"] = sorted(set(results) - {task_key(t) for t in remaining})
    report["run"] = dict(run, wall_s=round(time.perf_counter() - start, 2))
    if out is not None:
        write_atomic(out / "report.json", json.dumps(report, indent=2, allow_nan=False) + "\n")
    return report


def evaluate(theta: np.ndarray, config: config_lib.Config, scenario_list: list[Scenario] | None = None,
             analyses: set[str] | None = None, model_xml: str | None = None, tick: str = "numba",
             num_threads: int = 0, push_high_N: float = 300.0, push_tol_N: float = 1.0, push_probes: int = 4,
             floquet_eps: float = 2e-3, floquet_refine: int = 0, out_dir: str | None = None,
             progress: bool = False, randomize_models: int = 0, randomize_seed: int = 0) -> dict:
    """The evaluation of the policy theta (P,) trained with `config` (any rates: `eval_config` sets the
    paper's), as a report dict, without files unless out_dir is given.

    scenario_list: None runs every built-in scenario; analyses: a subset of scenarios.ANALYSES (None: all
    of them with the built-in scenarios, none with a list). progress: a progress bar and a line per task on
    stderr (default: silent). randomize_models > 0: each scenario of the list also on that many randomized
    models drawn from randomize_seed (`robustness`; numba tick). Returns what report.json would hold.
    """
    if scenario_list is None:
        scenario_list = list(scenarios.builtin_scenarios().values())
        analyses = set(ANALYSES) if analyses is None else set(analyses)
    analyses = set() if analyses is None else set(analyses)
    unknown = analyses - set(ANALYSES)
    if unknown:
        raise ValueError(f"evaluate: unknown analyses {sorted(unknown)}; known: {', '.join(ANALYSES)}")
    context = EvalContext(theta=np.asarray(theta, np.float32), config=eval_config(config), out_dir=out_dir,
                          model_xml=model_xml, tick=tick, num_threads=num_threads, push_probes=push_probes)
    tasks = plan_tasks(scenario_list, analyses, push_high_N, push_tol_N, floquet_eps, floquet_refine,
                       randomize_models, randomize_seed)
    return run_suite(context, tasks, header={"analyses": sorted(analyses)}, progress=progress, quiet=not progress)
