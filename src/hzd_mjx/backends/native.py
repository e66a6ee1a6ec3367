"""Native MuJoCo backend for CPUs: the numba kernel's controller between MuJoCo's physics steps, on all cores.

One rollout loop runs everything (training, evaluation): `native_loops.Kernel.rollout`, a whole batch of
episodes in one compiled call. Each simulation has its own MjData (`native_ffi.Simulations`, the backend's
one physics container) and runs its episode on one of the threads, controller and physics in turn (MuJoCo's
mj_step2 and mj_step1 called from numba), until its robot falls or its ticks are done; a per-tick recording
is optional. The PD law runs inside MuJoCo at every physics step (`robot.cassie.add_pd_actuators`), so the
controller runs once per control tick, not per step. The kernel agrees with the JAX task tick
(`task.core.Task.tick`) to float32 rounding; `native_reference.ReferenceBackend` runs the JAX tick for the
tests and evaluation's cross-checks.

Domain randomization (`env.randomize`): the backend draws a pool of randomized models (`pool`,
`robot.randomize.make_pool`, seeded by train.seed) and `evaluate` gives each episode one, chosen by its key
(`model_slots`); each simulation steps with its own model (`use_models`). The episodes' control latency
(`task.latency`) splits a tick's physics steps, their observation noise (`task.noise`) is the tick's.
Arrays are (num_envs, ...), one row per simulation; SI units (m, rad, s, N, N m).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.backends import common, native_ffi, native_loops
from hzd_mjx.config import Config
from hzd_mjx.kernel.core import make_spec
from hzd_mjx.robot import randomize
from hzd_mjx.task import core, episode as episode_lib


@dataclasses.dataclass(frozen=True)
class KernelStart:
    """A state of the backend's simulations to continue from (`NativeBackend.run_recorded`)."""

    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    fs: np.ndarray  # (N, FLOAT.size) the controller's float rows
    ist: np.ndarray  # (N, INT.size) its int rows
    tick: Any  # the next tick's index (a robot that fell stays where it fell): an int, or (N,) ints where
    #            the simulations were given different numbers of ticks

    def rows(self, index) -> "KernelStart":
        """The simulations at `index` (e.g. np.zeros(m, int) repeats simulation 0 m times)."""
        tick = self.tick if np.ndim(self.tick) == 0 else np.asarray(self.tick)[index]
        return KernelStart(self.qpos[index], self.qvel[index], self.fs[index], self.ist[index], tick)

    def first_tick(self) -> int:
        """The one tick every simulation continues from (ValueError if they differ)."""
        ticks = np.unique(np.asarray(self.tick))
        if ticks.size != 1:
            raise ValueError("native backend: a run starts every simulation at one tick")
        return int(ticks[0])


@dataclasses.dataclass(frozen=True)
class KernelRun:
    """What `NativeBackend.run_recorded` returns."""

    result: core.RolloutResult
    recording: native_loops.Recording | None  # None without a capacity
    end: KernelStart  # every simulation where it stopped: its state after the last tick's physics


@dataclasses.dataclass
class NativeBackend:
    """Evaluates batches of policy parameter vectors on `num_envs` native simulations (the numba kernel).

    Args:
        config: the configuration.
        num_envs: the batch size.
        num_threads: numba threads; 0 = all.
        model: the configured Cassie variant with PD servos (`common.make_training_model`) where None.
    """

    config: Config
    num_envs: int
    num_threads: int = 0
    model: mujoco.MjModel | None = None

    def __post_init__(self) -> None:
        if self.model is None:
            self.model = common.make_training_model(self.config)
        self.index = index = common.ModelIndex.of(self.model)
        self.task = task = core.make_task(self.config, index.layout)
        self.num_diverged = 0
        self._episodes = jax.jit(lambda keys: common.batch_episodes(task, keys))
        self._initial_qpos = jax.jit(lambda episodes: common.batch_initial_qpos(index, episodes))
        self._start = common.make_batch_start(task, index, self.config.env.control_dt_s)
        self.kernel = native_loops.Kernel(make_spec(task, index.servo_ids), self.num_envs)
        self.sims = native_ffi.Simulations(self.model, self.num_envs, native_ffi.mujoco_functions())
        self.pool: tuple[randomize.Randomized, ...] = ()  # `env.randomize`'s models (`make_pool`), seeded
        ranges = self.config.env.randomize
        if ranges.models_enabled:
            self.pool = common.make_pool(self.config, self.model)
            self._slot = jax.jit(functools.partial(common.batch_model_slots, num_models=ranges.num_models))

    def episodes(self, keys: jax.Array) -> episode_lib.Episode:
        """The episodes (schedules of commands and pushes) of reset keys (N,): a batched Episode of N rows. The
        same key gives the same episode on every backend."""
        return self._episodes(keys)

    def initial_qpos(self, episodes: episode_lib.Episode) -> np.ndarray:
        """(N, nq) float64: the reset poses of a batched Episode (free joint: position m, unit quaternion;
        joints rad)."""
        return np.asarray(self._initial_qpos(episodes), np.float64)

    def model_slots(self, keys: jax.Array) -> np.ndarray:
        """(N,) int: the pool model of each reset key's episode (`task.episode.model_slot`); zeros without a pool."""
        if not self.pool:
            return np.zeros(len(keys), np.int64)
        return np.asarray(self._slot(keys))

    def use_models(self, models: "list[mujoco.MjModel] | None") -> None:
        """Simulation b steps with models[b] (num_envs models of the nominal model's sizes, e.g. `pool` models)
        until the next call; None: the nominal model everywhere."""
        self.sims.use_models(models)

    def run_recorded(self, thetas: np.ndarray, episodes: episode_lib.Episode, num_ticks, capacity: int = 0,
                     start: KernelStart | None = None) -> KernelRun:
        """Rollouts of the batch, each simulation for its own number of ticks (until its robot falls).

        Args:
            thetas: (num_envs, P) policy parameters.
            episodes: a batched Episode of num_envs rows.
            num_ticks: () or (num_envs,) ints.
            capacity: the rows per simulation of the per-tick `native_loops.Recording` (0: none).
            start: continue from a saved state (a `KernelRun`'s `end`) instead of the episode's reset.

        Returns:
            The results, the recording (None for capacity 0) and where every simulation ended.
        """
        thetas = jnp.asarray(thetas, jnp.float32)
        if start is None:
            self.sims.reset(self.initial_qpos(episodes), None, self.num_threads)
            state, first_tick = self.kernel.start(thetas, self._start(thetas, episodes, *self.sims.arrays()),
                                                  episodes), 0
        else:
            first_tick = start.first_tick()
            self.sims.reset(start.qpos, start.qvel, self.num_threads)
            state = self.kernel.resume(thetas, start.fs.copy(), start.ist.copy(), episodes)
        recording = (native_loops.Recording.empty(self.num_envs, capacity, self.model.nq + self.model.nv)
                     if capacity > 0 else None)
        env = self.config.env
        clock = native_loops.Clock(first_tick, env.substeps, env.physics_dt_s, 0.0)
        self.kernel.rollout(state, self.sims, clock, num_ticks, self.num_threads, record=recording)
        qpos, qvel, _, _ = self.sims.arrays()
        next_tick = first_tick + np.broadcast_to(np.asarray(num_ticks, np.int64), (self.num_envs,))
        next_tick = int(next_tick[0]) if np.all(next_tick == next_tick[0]) else next_tick
        return KernelRun(self._finish(self.kernel.result(state, env.substeps)), recording,
                         KernelStart(qpos, qvel, state.fs.copy(), state.ist.copy(), next_tick))

    def rollout(self, thetas: np.ndarray, episodes: episode_lib.Episode,
                num_ticks: int | None = None) -> core.RolloutResult:
        """The results of `run_recorded` from the episodes' reset, num_ticks (default: the episode's) each."""
        num_ticks = self.config.env.num_ticks if num_ticks is None else num_ticks
        return self.run_recorded(thetas, episodes, num_ticks).result

    def evaluate(self, thetas: np.ndarray, keys: jax.Array) -> core.RolloutResult:
        """Rollouts of thetas (N, P) with reset keys (N,); N any multiple of num_envs. With `env.randomize`, the
        episode of key i walks on pool model `model_slots(keys)[i]`."""
        episodes, slots = self._episodes(keys), self.model_slots(keys)

        def run_batch(rows, batch_thetas, batch_episodes):
            if self.pool:
                self.use_models([self.pool[slot].model for slot in slots[rows]])
            return self.rollout(batch_thetas, batch_episodes)

        return common.in_batches(np.asarray(thetas), episodes, self.num_envs, run_batch)

    def _finish(self, result: core.RolloutResult) -> core.RolloutResult:
        self.num_diverged = common.count_diverged("native", result, self.num_diverged, "NaN/inf or reset")
        return result
