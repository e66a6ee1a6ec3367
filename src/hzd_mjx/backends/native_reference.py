"""The JAX reference on native MuJoCo: the task's own tick (`task.core.Task.tick`, jitted and vmapped) between
the physics steps of a `mujoco.batch.Batch`, tick after tick in Python.

Not a production path: training and evaluation run `native.NativeBackend` (the numba kernel). This is what the
kernel is checked against: the tests drive it tick by tick through its public tick-level interface
(`episodes`, `initial_qpos`, `reset`, `qpos`, `qvel`, `time`, `kinematics`, `initial_carry`, `layers`,
`finite`, `jax_tick`, `apply`, `controls`, `step`), and evaluation's `--tick jax` runs its scenarios here
with a recorder that reads the JAX task's carry. It steps the batch's one model with whole ticks: no
`env.randomize` models, no control latency. Arrays are (num_envs, ...); SI units.

The policy's parameters are split into their layers once per rollout (`layers`) and flattened again inside
the jitted tick, where XLA folds the flatten with the policy's own unravel: the tick then reads each
member's weights in place instead of copying them out of the flat vector.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import mujoco
import mujoco.batch

from hzd_mjx.backends import common
from hzd_mjx.config import Config, ConfigError
from hzd_mjx.task import core, episode as episode_lib

# Called after every tick with (tick index, time_s, batch, carry): recording for evaluation and tests.
Recorder = Callable[[int, float, mujoco.batch.Batch, core.Carry], None]
# Called before every tick with (tick index, backend): the tests' hook (e.g. to corrupt one simulation's state).
Inject = Callable[[int, "ReferenceBackend"], None]
# A saved state to continue from: (qpos (N, nq), qvel (N, nv), carry, first tick).
Start = tuple[np.ndarray, np.ndarray, core.Carry, int]


def _make_tick(task: core.Task, index: common.ModelIndex, dt: float):
    """The jitted, vmapped JAX tick on the batch's arrays (see `ReferenceBackend.jax_tick`)."""

    def tick(tick_index, layers, carry, episodes, qpos, qvel, site_xpos, subtree_com, finite):
        thetas = jax.vmap(lambda tree: ravel_pytree(tree)[0])(layers)  # folded away by XLA, see above
        time_s = tick_index.astype(jnp.float32) * dt
        robots = jax.vmap(lambda *a: common.robot_from_arrays(index, time_s, *a))(qpos, qvel, site_xpos, subtree_com)
        return jax.vmap(task.tick)(thetas, carry, robots, episodes, finite)

    return jax.jit(tick)


@dataclasses.dataclass
class ReferenceBackend:
    """The JAX tick on `num_envs` native simulations of one `mujoco.batch.Batch` (model: as `NativeBackend`'s)."""

    config: Config
    num_envs: int
    num_threads: int = 0
    model: mujoco.MjModel | None = None

    def __post_init__(self) -> None:
        ranges = self.config.env.randomize
        if ranges.models_enabled or ranges.latency_enabled:
            key = "env.randomize.latency_s" if ranges.latency_enabled else "env.randomize"
            raise ConfigError(f"config: {key}: the JAX reference steps one model with whole ticks; the native "
                              "backend (`NativeBackend`, the numba kernel) randomizes")
        if self.model is None:
            self.model = common.make_training_model(self.config)
        self.index = index = common.ModelIndex.of(self.model)
        self.task = task = core.make_task(self.config, index.layout)
        self.batch = mujoco.batch.Batch(self.model, self.num_envs, self.num_threads, persistent=True)
        self._qpos, self._qvel = self.batch.bind("qpos"), self.batch.bind("qvel")
        self._ctrl, self._xfrc, self._time = self.batch.bind("ctrl"), self.batch.bind("xfrc_applied"), self.batch.bind("time")
        self.num_diverged = 0
        self._episodes = jax.jit(lambda keys: common.batch_episodes(task, keys))
        self._initial_qpos = jax.jit(lambda episodes: common.batch_initial_qpos(index, episodes))
        self._start = common.make_batch_start(task, index, self.config.env.control_dt_s)
        self._tick = _make_tick(task, index, self.config.env.control_dt_s)
        self._layers = jax.jit(jax.vmap(task.policy.unravel))
        self._result = jax.jit(jax.vmap(task.result))

    def episodes(self, keys: jax.Array) -> episode_lib.Episode:
        """The batched Episode (N rows) of reset keys (N,), as `NativeBackend.episodes`."""
        return self._episodes(keys)

    def initial_qpos(self, episodes: episode_lib.Episode) -> np.ndarray:
        """(N, nq) float64: the reset poses of a batched Episode."""
        return np.asarray(self._initial_qpos(episodes), np.float64)

    def reset(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Every simulation at qpos (N, nq) and qvel (N, nv; m/s, rad/s; default zero), clock 0, zero controls
        and forces, the forward dynamics computed (kinematics included)."""
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:] = qpos
        self._qvel[:] = 0.0 if qvel is None else qvel
        self._ctrl[:] = 0.0
        self._xfrc[:] = 0.0
        self.batch.forward()

    @property
    def qpos(self) -> np.ndarray:
        """(N, nq) the batch's joint positions: a live view (a write changes the simulation's state)."""
        return self._qpos

    @property
    def qvel(self) -> np.ndarray:
        """(N, nv) the batch's joint velocities (m/s, rad/s): a live view."""
        return self._qvel

    @property
    def time(self) -> np.ndarray:
        """(N,) the batch's simulation clocks (s): a live view."""
        return self._time

    def kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """(site_xpos (N, nsite, 3), subtree_com (N, nbody, 3)) in m, world frame, as the last batch call
        (reset, step) computed them: read-only arrays that MuJoCo refreshes in place at every call."""
        return self.batch.bind("site_xpos"), self.batch.bind("subtree_com")

    def initial_carry(self, thetas: np.ndarray, episodes: episode_lib.Episode) -> core.Carry:
        """The batched task carry of tick 0 (`core.Task.start`) for thetas (N, P) on the robots the batch holds
        now (call `reset` first)."""
        return self._start(jnp.asarray(thetas, jnp.float32), episodes, self._qpos, self._qvel, *self.kinematics())

    def layers(self, thetas: np.ndarray) -> Any:
        """thetas (N, P) split into the policy's layers (a pytree of (N, ...) arrays), as `jax_tick` takes them."""
        return self._layers(jnp.asarray(thetas, jnp.float32))

    def finite(self, expected_time: float) -> np.ndarray:
        """(N,) bool: qpos and qvel are finite and the clock reads expected_time (s, within half a physics step;
        MuJoCo restarts the clock of a simulation it reset after a divergence)."""
        return (np.isfinite(self._qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1)
                & (np.abs(self._time - expected_time) < 0.5 * self.config.env.physics_dt_s))

    def jax_tick(self, tick: int, layers: Any, carry: core.Carry, episodes: episode_lib.Episode,
                 finite: np.ndarray) -> tuple[core.Carry, jax.Array, jax.Array]:
        """One control tick of the JAX task on the robots the batch holds now, at time tick * control_dt_s:
        (carry, servo (N, 3, 10) float32, force (N, 3) float32 N). Nothing is written to the batch (`apply`)."""
        site_xpos, subtree_com = self.kinematics()
        return self._tick(jnp.asarray(tick), layers, carry, episodes, self._qpos, self._qvel, site_xpos,
                          subtree_com, finite)

    def apply(self, servo: np.ndarray, force: np.ndarray) -> None:
        """Writes the controls held until the next tick: servo (N, 3, 10), the ctrl of the PD servos (rows u0 in
        N m, -kp in N m/rad, -kd in N m s/rad), and force (N, 3), the push on the pelvis (N, world frame)."""
        self._ctrl[:, self.index.servo_ids] = servo
        self._xfrc[:, self.index.layout.pelvis_body, :3] = force

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        """(servo (N, 3, 10), force (N, 3)): copies of the controls the batch holds, as `apply` takes them."""
        return self._ctrl[:, self.index.servo_ids], self._xfrc[:, self.index.layout.pelvis_body, :3].copy()

    def step(self, alive: np.ndarray, expected_time: float) -> float:
        """Steps the simulations where alive (N,) bool is set for one control period (`substeps` physics steps)
        and returns the new expected time (s); the others keep the shared clock without being stepped."""
        env = self.config.env
        if alive.all():
            self.batch.step(nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
            return expected_time + env.substeps * env.physics_dt_s
        ids = np.flatnonzero(alive)
        if ids.size:
            self.batch.step(ids=ids, nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        expected_time += env.substeps * env.physics_dt_s
        self._time[~alive] = expected_time  # resting simulations keep the shared clock
        return expected_time

    def rollout(self, thetas: np.ndarray, episodes: episode_lib.Episode, num_ticks: int | None = None,
                recorder: Recorder | None = None, inject: Inject | None = None,
                start: Start | None = None) -> core.RolloutResult:
        """num_envs rollouts of thetas (N, P) on a batched Episode, to the end of the episode or of num_ticks.

        Args:
            recorder: called after each tick.
            inject: called before each tick.
            start: (qpos, qvel, carry, first tick) to continue from instead of the episode's reset (num_ticks
                then counts from that tick).
        """
        num_ticks = self.config.env.num_ticks if num_ticks is None else num_ticks
        if np.any(np.asarray(episodes.latency_steps) != 0):
            raise RuntimeError("reference backend: control latency needs the native backend; this loop steps "
                               "whole ticks")
        qpos, qvel, carry, first_tick = (self.initial_qpos(episodes), None, None, 0) if start is None else start
        self.reset(qpos, qvel)
        if carry is None:
            carry = self.initial_carry(thetas, episodes)
        layers, expected_time = self.layers(thetas), 0.0
        for tick in range(first_tick, first_tick + num_ticks):
            if inject is not None:
                inject(tick, self)
            carry, servo, force = self.jax_tick(tick, layers, carry, episodes, self.finite(expected_time))
            alive = np.asarray(carry.alive)
            if recorder is not None:
                recorder(tick, tick * self.config.env.control_dt_s, self.batch, carry)
            if not alive.any():
                break
            self.apply(np.asarray(servo), np.asarray(force))
            expected_time = self.step(alive, expected_time)
        return self._finish(jax.tree.map(np.asarray, self._result(carry)))

    def evaluate(self, thetas: np.ndarray, keys: jax.Array) -> core.RolloutResult:
        """Rollouts of thetas (N, P) with reset keys (N,); N any multiple of num_envs."""
        return common.in_batches(np.asarray(thetas), self._episodes(keys), self.num_envs,
                                 lambda rows, batch_thetas, batch_episodes: self.rollout(batch_thetas, batch_episodes))

    def _finish(self, result: core.RolloutResult) -> core.RolloutResult:
        self.num_diverged = common.count_diverged("reference", result, self.num_diverged, "NaN/inf or reset")
        return result
