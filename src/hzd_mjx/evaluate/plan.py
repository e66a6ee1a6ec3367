"""An evaluation plan: the context every task needs (`EvalContext`), the task types (`ScenarioTask`,
`PushSearchTask`, `FloquetTask`, `RandomizedTask`), the analyses' settings (`EvalSettings`), the key of each
task's result in the report (`task_key`) and the plan of a selection of scenarios and analyses (`plan_tasks`).
`hzd_mjx.evaluate.suite` runs the tasks and re-exports every name here.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hzd_mjx import config as config_lib
from hzd_mjx.evaluate import scenarios
from hzd_mjx.evaluate.scenarios import Scenario

LIMIT_CYCLE_SCENARIO = "fixed_speed"  # 0.5 m/s, 20 s (Fig. 10)
PUSH_SEARCH_SPEED = 0.5  # m/s


@dataclasses.dataclass(frozen=True)
class EvalContext:
    """What every task needs: the policy, the evaluation config, where the files go and how the tasks run."""

    theta: np.ndarray  # (P,) policy parameters
    config: config_lib.Config  # the evaluation config (see `suite.eval_config`)
    out_dir: str | None  # None: no files (no CSV, figures or videos), only the report's entries
    model_xml: str | None = None  # a Cassie MJCF with Agility's names; None: the project's full model
    csv_hz: float = 200.0
    video: bool = False
    tick: str = "numba"  # runner.TICKS: the kernel that trains, or the JAX reference (no Floquet analysis)
    num_threads: int = 0  # numba tick: threads of the batches (0: all cores)
    push_probes: int = 4  # forces probed per direction and round of the push search (`max_survivable_forces`)


@dataclasses.dataclass(frozen=True)
class EvalSettings:
    """The analyses' numbers and the model: what `plan_tasks` and `suite.evaluate` take beyond the selection."""

    model_xml: str | None = None  # a Cassie MJCF with Agility's names; None: the project's full model
    push_high_N: float = 300.0  # upper end of the push search
    push_tol_N: float = 1.0  # push search resolution
    push_probes: int = 4  # forces probed per direction and round of the push search
    floquet_eps: float = 2e-3  # finite-difference step of the stride map (rad, m; x10 for velocities)


@dataclasses.dataclass(frozen=True)
class ScenarioTask:
    scenario: Scenario
    limit_cycle: bool = False  # also compute limit cycles and symmetry from this run


@dataclasses.dataclass(frozen=True)
class RandomizedTask:
    """A scenario on num_models randomized models (`evaluate.robustness`), drawn from the seed."""

    scenario: Scenario
    num_models: int
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class PushSearchTask:
    direction: str  # a key of scenarios.PUSH_DIRECTIONS
    low_N: float = 0.0
    high_N: float = 300.0
    tol_N: float = 1.0


@dataclasses.dataclass(frozen=True)
class FloquetTask:
    eps: float = 2e-3  # finite-difference step of the stride map (`stability.FloquetSettings.eps`)
    speed: float = 0.5  # m/s, the speed of the step check and of the report's headline multipliers


def task_key(task) -> str:
    """The key of the task's result: the scenario's name, push_search/<direction>, randomized/<name>, floquet."""
    if isinstance(task, ScenarioTask):
        return task.scenario.name
    if isinstance(task, PushSearchTask):
        return f"push_search/{task.direction}"
    if isinstance(task, RandomizedTask):
        return f"randomized/{task.scenario.name}"
    return "floquet"


def plan_tasks(selected_scenarios: list[Scenario], analyses: set[str], settings: EvalSettings = EvalSettings(),
               randomize_models: int = 0, randomize_seed: int = 0) -> list:
    """The tasks of a selection, slowest first: push searches, then Floquet, then scenarios, then the
    scenarios on randomized models. The limit-cycle analysis runs on the fixed-speed scenario, added if not
    selected.

    Args:
      selected_scenarios: the scenarios to run.
      analyses: a subset of scenarios.ANALYSES.
      settings: the push search's range and resolution, the Floquet map's step.
      randomize_models: > 0: each selected scenario also on that many randomized models.
      randomize_seed: the seed those models are drawn from.

    Returns:
      The tasks (ScenarioTask, PushSearchTask, FloquetTask, RandomizedTask).
    """
    tasks: list = []
    if "push_search" in analyses:
        tasks += [PushSearchTask(direction, 0.0, settings.push_high_N, settings.push_tol_N)
                  for direction in scenarios.PUSH_DIRECTIONS]
    if "floquet" in analyses:
        tasks.append(FloquetTask(settings.floquet_eps, PUSH_SEARCH_SPEED))
    chosen = list(selected_scenarios)
    if "limit_cycle" in analyses and LIMIT_CYCLE_SCENARIO not in [s.name for s in chosen]:
        chosen.append(scenarios.builtin_scenarios()[LIMIT_CYCLE_SCENARIO])
    tasks += [ScenarioTask(s, limit_cycle="limit_cycle" in analyses and s.name == LIMIT_CYCLE_SCENARIO) for s in chosen]
    if randomize_models > 0:
        tasks += [RandomizedTask(s, randomize_models, randomize_seed) for s in selected_scenarios]
    return tasks
