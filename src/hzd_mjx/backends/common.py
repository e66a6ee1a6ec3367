"""What both physics backends share: the training model and the batched, jitted task functions."""

from __future__ import annotations

import dataclasses
import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.config import Config
from hzd_mjx.robot import cassie, names, randomize
from hzd_mjx.task import core, episode as episode_lib, observation


def make_training_model(config: Config, model_xml: str | None = None) -> mujoco.MjModel:
    """The model a backend steps: Cassie (or the MJCF at model_xml) with the PD servos added."""
    env = config.env
    if model_xml is None:
        spec = cassie.make_spec(env.model_variant, env.physics_dt_s, env.solver_iterations, env.ls_iterations)
    else:
        spec = mujoco.MjSpec.from_file(str(model_xml))
        spec.option.timestep = env.physics_dt_s
    return cassie.add_pd_actuators(spec).compile()


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Static ids of one compiled model."""

    layout: names.Layout
    servo_ids: np.ndarray  # (3, 10) actuator ids of the u0/kp/kd servos
    standing_qpos: np.ndarray  # (nq,)

    @classmethod
    def of(cls, model: mujoco.MjModel) -> "ModelIndex":
        return cls(names.make_layout(model), cassie.pd_actuator_ids(model), cassie.standing_qpos(model))


def make_pool(config: Config, model: mujoco.MjModel) -> tuple[randomize.Randomized, ...]:
    """`env.randomize`'s pool of randomized copies of model (`robot.randomize.make_pool`, seeded by train.seed);
    empty when no model quantity is randomized. Both backends draw the same pool from the same config."""
    ranges = config.env.randomize
    if not ranges.models_enabled:
        return ()
    return randomize.make_pool(model, ranges, ranges.num_models, config.train.seed)


def batch_model_slots(keys: jax.Array, num_models: int) -> jax.Array:
    """(N,) keys -> (N,) int32: the pool model each key's episode walks on (`task.episode.model_slot`)."""
    return jax.vmap(lambda key: episode_lib.model_slot(key, num_models))(keys)


def robot_from_arrays(index: ModelIndex, time_s, qpos, qvel, site_xpos, subtree_com):
    return observation.robot_state(index.layout, time_s, qpos, qvel, site_xpos, subtree_com)


def batch_episodes(task: core.Task, keys: jax.Array) -> episode_lib.Episode:
    """(N,) keys -> (N,) episodes; the same key gives the same episode on every backend."""
    return jax.vmap(task.sample_episode)(keys)


def batch_initial_qpos(index: ModelIndex, episodes: episode_lib.Episode) -> jax.Array:
    standing = jnp.asarray(index.standing_qpos, jnp.float32)
    return jax.vmap(lambda e: episode_lib.initial_qpos(standing, index.layout, e))(episodes)


def make_batch_start(task: core.Task, index: ModelIndex, control_dt_s: float):
    """jitted (thetas (N, P), episodes, qpos (N, nq), qvel, site_xpos, subtree_com) -> the batched `core.Carry`
    of a rollout's tick 0 (`core.Task.start` on the robots those arrays describe)."""

    def start(thetas, episodes, qpos, qvel, site_xpos, subtree_com):
        time_s = jnp.asarray(0).astype(jnp.float32) * control_dt_s
        robots = jax.vmap(lambda *a: robot_from_arrays(index, time_s, *a))(qpos, qvel, site_xpos, subtree_com)
        return jax.vmap(task.start)(thetas, episodes, robots)

    return jax.jit(start)


def count_diverged(backend: str, result: core.RolloutResult, so_far: int, cause: str) -> int:
    """The backend's running count of diverged rollouts after `result`, with a RuntimeWarning naming backend,
    cause (what counts as diverged there) and both counts when result has any."""
    diverged = int(np.asarray(result.diverged).sum())
    if diverged:
        warnings.warn(f"{backend} backend: {diverged} rollout(s) diverged ({cause}) and count as falls with the "
                      f"worst return ({so_far + diverged} so far)", RuntimeWarning, stacklevel=3)
    return so_far + diverged


def in_batches(thetas: np.ndarray, episodes: episode_lib.Episode, num_envs: int,
               run_batch: Callable[[slice, np.ndarray, episode_lib.Episode], core.RolloutResult]) -> core.RolloutResult:
    """The rollouts of thetas (N, P) and their episodes (N,), num_envs at a time: run_batch(rows, thetas[rows],
    episodes[rows]) for consecutive row slices, the results concatenated in order. N must be a multiple of
    num_envs (a ValueError says so otherwise)."""
    count = thetas.shape[0]
    if count % num_envs:
        raise ValueError(f"{count} rollouts do not split into batches of {num_envs} simulations")
    results = []
    for start in range(0, count, num_envs):
        rows = slice(start, start + num_envs)
        results.append(run_batch(rows, thetas[rows], jax.tree.map(lambda x: x[rows], episodes)))
    return jax.tree.map(lambda *xs: np.concatenate(xs), *results)
