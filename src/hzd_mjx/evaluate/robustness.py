"""Robustness to the model (`python -m hzd_mjx.evaluate --randomize N`): each scenario on N randomized
copies of the evaluation model, drawn from `EVAL_RANDOMIZE` (`robot.randomize`), each run with its own control
latency and observation noise (`run_draws`), on the numba tick.

The runs go as batches of at most `MAX_BATCH` simulations, one simulation per (scenario, model), through
`runner.simulate_batch`. A scenario's report entry (`summarize_randomized`) has its survival rate, the
percentiles of the per-step velocity tracking errors of the runs that walked to the end, every run's drawn
values and scores, and, with an output directory, a figure of survival against each drawn value.
"""

from __future__ import annotations

import pathlib

import numpy as np

from hzd_mjx.config import MAX_LATENCY_TICKS, RandomizeConfig
from hzd_mjx.evaluate import metrics, plots
from hzd_mjx.evaluate.plan import EvalContext, RandomizedTask, task_key
from hzd_mjx.evaluate.scenarios import Scenario
from hzd_mjx.evaluate.schema import RandomizedEntry
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.robot import randomize

# The default evaluation ranges (README, "Robustness"): link masses +-20 %, 0 to 10 kg on the pelvis, floor
# friction 0.25 to 1.2, joint damping x0.5 to x3, motor strength x0.7 to x1.2, control latency 0 to 2 ms, and
# observation noise 0 to 2 times Cassie's sensor levels (`hzd.policy.INPUT_NOISE_STD`).
EVAL_RANDOMIZE = RandomizeConfig(mass_scale=(0.8, 1.2), payload_kg=(0.0, 10.0), friction=(0.25, 1.2),
                                 damping_scale=(0.5, 3.0), strength_scale=(0.7, 1.2), latency_s=(0.0, 0.002),
                                 obs_noise_scale=(0.0, 2.0))
# A run's own quantities, drawn per run beside its model's (`run_draws`).
RUN_QUANTITIES = ("latency_s", "obs_noise_scale")
PERCENTILES = (10, 50, 90)
MAX_BATCH = 32  # simulations per batch: each records every control tick of its scenario


def eval_models(nominal, num_models: int, seed: int, ranges: RandomizeConfig = EVAL_RANDOMIZE) -> tuple:
    """num_models randomized copies of nominal (`robot.randomize.make_pool`): model i is the same for a seed
    whatever num_models is."""
    return randomize.make_pool(nominal, ranges, num_models, seed)


def run_draws(num_models: int, seed: int, physics_dt_s: float, substeps: int,
              ranges: RandomizeConfig = EVAL_RANDOMIZE) -> list[tuple[dict, dict]]:
    """Each run's own draws, from NumPy's SeedSequence (seed mod 2^64, i, 1), a stream apart from the model's:
    the latency in whole physics steps (the value reported), the noise scale and a uint32 noise seed.

    Args:
      num_models: the runs, one per model.
      seed: the draws' seed.
      physics_dt_s: the physics step the latency is a whole number of.
      substeps: physics steps per control tick (the latency is at most MAX_LATENCY_TICKS ticks).
      ranges: the ranges drawn from.

    Returns:
      Per model i, (its run's drawn values {RUN_QUANTITIES: value}, the Episode fields that apply them
      (`runner.with_values`)).
    """
    draws = []
    for i in range(num_models):
        rng = np.random.default_rng([seed % 2**64, i, 1])
        u_latency, u_scale = rng.random(2)
        steps = int(np.round((ranges.latency_s[0] + (ranges.latency_s[1] - ranges.latency_s[0]) * u_latency) / physics_dt_s))
        if steps > MAX_LATENCY_TICKS * substeps:
            raise ValueError(f"randomized evaluation: a latency of {steps} physics steps exceeds {MAX_LATENCY_TICKS} ticks")
        scale = float(np.float32(ranges.obs_noise_scale[0] + (ranges.obs_noise_scale[1] - ranges.obs_noise_scale[0]) * u_scale))
        values = {"latency_s": steps * physics_dt_s, "obs_noise_scale": scale}
        draws.append((values, {"latency_steps": steps, "obs_noise_scale": scale,
                               "noise_seed": int(rng.integers(0, 2**32))}))
    return draws


def step_errors(traj: Trajectory, scenario: Scenario) -> np.ndarray:
    """(K, 2) |per-step vx, vy - command| (m/s) of the complete steps in the scenario's tracking window
    (`metrics.tracking_error`'s steps)."""
    steps = metrics.per_step_velocity(traj)
    keep = steps.t_mid >= scenario.duration_s - scenario.tracking_window_s
    return np.abs(steps.v[keep] - steps.cmd[keep, :2]).reshape(-1, 2)


def summarize_randomized(task: RandomizedTask, values: list[dict], trajectories: list[Trajectory]) -> RandomizedEntry:
    """A scenario's `randomized` entry from its runs (one trajectory per run) and their drawn values (one dict
    per run: the model's and the run's own)."""
    scenario = task.scenario
    runs, errors = [], []
    for drawn, traj in zip(values, trajectories):
        fell = bool(np.any(traj.fell))
        runs.append({"values": drawn, "fell": fell, "survived_s": metrics.survived_s(traj, scenario.duration_s),
                     "tracking_error": metrics.tracking_error(traj, scenario.tracking_window_s, scenario.duration_s)})
        if not fell:
            errors.append(step_errors(traj, scenario))
    walked = np.concatenate(errors) if errors else np.zeros((0, 2))
    percentiles = {name: np.percentile(walked[:, i], PERCENTILES).tolist() if len(walked) else None
                   for i, name in enumerate(("vx_mps", "vy_mps"))}
    return {
        "num_models": task.num_models, "seed": task.seed,
        "ranges": ranges_json(),
        "survival_rate": float(np.mean([not run["fell"] for run in runs])),
        "tracking_error_percentiles": dict(percentiles, percentiles=list(PERCENTILES), num_steps=len(walked),
                                           num_runs=len(errors)),
        "runs": runs,
    }


def run_randomized(context: EvalContext, tasks: list[RandomizedTask], config, nominal=None) -> dict[str, dict]:
    """The tasks' scenarios, all of one physics step, on their randomized models -> {task key: entry}.

    config: the evaluation config at that step; nominal: the evaluation model with the PD servos (None: the
    project's model from config), which the randomized models are copies of. Writes
    randomized/<scenario>.png when context.out_dir is set."""
    if context.tick != "numba":
        raise ValueError("randomized evaluation runs on the numba tick (the jax tick steps one model)")
    from hzd_mjx.backends import common
    from hzd_mjx.evaluate import runner

    nominal = nominal if nominal is not None else common.make_training_model(config)
    env = config.env
    pools = {task_key(t): eval_models(nominal, t.num_models, t.seed) for t in tasks}
    draws = {task_key(t): run_draws(t.num_models, t.seed, env.physics_dt_s, env.substeps) for t in tasks}
    runs = [(t, entry, draw) for t in tasks for entry, draw in zip(pools[task_key(t)], draws[task_key(t)])]
    trajectories: list[Trajectory] = []
    for start in range(0, len(runs), MAX_BATCH):
        batch = runs[start:start + MAX_BATCH]
        trajectories += runner.simulate_batch([t.scenario for t, _, _ in batch], context.theta, config, nominal,
                                       num_threads=context.num_threads, models=[e.model for _, e, _ in batch],
                                       episode_values=[d[1] for _, _, d in batch])
    results, offset = {}, 0
    for task in tasks:
        pool = pools[task_key(task)]
        values = [{**entry.values, **draw[0]} for entry, draw in zip(pool, draws[task_key(task)])]
        result = summarize_randomized(task, values, trajectories[offset:offset + len(pool)])
        offset += len(pool)
        if context.out_dir is not None:
            folder = pathlib.Path(context.out_dir) / "randomized"
            folder.mkdir(parents=True, exist_ok=True)
            path = plots.plot_survival_vs_values(
                [run["values"] for run in result["runs"]], [not run["fell"] for run in result["runs"]],
                folder / f"{task.scenario.name}.png", f"{task.scenario.name}, {len(pool)} randomized models")
            result["figure"] = str(path.relative_to(context.out_dir))
        results[task_key(task)] = result
    return results


def ranges_json(ranges: RandomizeConfig = EVAL_RANDOMIZE) -> dict:
    """The ranges as report.json holds them."""
    return {name: getattr(ranges, name) for name in (*randomize.QUANTITIES, *RUN_QUANTITIES)}
