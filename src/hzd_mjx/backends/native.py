"""Native MuJoCo backend for CPUs: `mujoco.batch.Batch` on a thread pool, the jitted task on the whole batch.

Per control tick: read the batch's live qpos/qvel (and kinematics computed by the previous step), run the
jitted, vmapped `Task.tick` once for all simulations, write the servo controls and push forces, then step
only the simulations still alive for `substeps` physics steps. The PD law runs inside MuJoCo at every
physics step (`robot.cassie.add_pd_actuators`), so Python is visited once per control tick, not per step.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

import mujoco
import mujoco.batch

from hzd_mjx.backends import common
from hzd_mjx.config import Config
from hzd_mjx.task import core, episode as episode_lib

# Called after every tick with (tick index, time_s, batch, carry): recording for evaluation and tests.
Recorder = Callable[[int, float, mujoco.batch.Batch, core.Carry], None]


@dataclasses.dataclass
class NativeBackend:
    """Evaluates batches of policy parameter vectors on `num_envs` native simulations."""

    config: Config
    num_envs: int
    num_threads: int = 0
    model: mujoco.MjModel | None = None  # default: the configured Cassie variant with PD servos

    def __post_init__(self) -> None:
        if self.model is None:
            self.model = common.make_training_model(self.config)
        self.index = common.ModelIndex.of(self.model)
        self.task = core.make_task(self.config, self.index.layout)
        self.batch = mujoco.batch.Batch(self.model, self.num_envs, self.num_threads, persistent=True)
        self._qpos = self.batch.bind("qpos")
        self._qvel = self.batch.bind("qvel")
        self._ctrl = self.batch.bind("ctrl")
        self._xfrc = self.batch.bind("xfrc_applied")
        self._time = self.batch.bind("time")
        self.num_diverged = 0
        task, index = self.task, self.index
        dt = self.config.env.control_dt_s

        def observe(tick, qpos, qvel, site_xpos, subtree_com):
            time_s = tick.astype(jnp.float32) * dt
            return jax.vmap(lambda *a: common.robot_from_arrays(index, time_s, *a))(qpos, qvel, site_xpos, subtree_com)

        def start(thetas, episodes, qpos, qvel, site_xpos, subtree_com):
            robots = observe(jnp.asarray(0), qpos, qvel, site_xpos, subtree_com)
            return jax.vmap(task.start)(thetas, episodes, robots)

        def tick(tick_index, thetas, carry, episodes, qpos, qvel, site_xpos, subtree_com, finite):
            robots = observe(tick_index, qpos, qvel, site_xpos, subtree_com)
            carry, servo, force = jax.vmap(task.tick)(thetas, carry, robots, episodes, finite)
            return carry, servo, force

        self._episodes = jax.jit(lambda keys: common.batch_episodes(task, keys))
        self._initial_qpos = jax.jit(lambda episodes: common.batch_initial_qpos(index, episodes))
        self._start = jax.jit(start)
        self._tick = jax.jit(tick)
        self._result = jax.jit(jax.vmap(task.result))

    # -----------------------------------------------------------------------------------------
    def _kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        return self.batch.bind("site_xpos"), self.batch.bind("subtree_com")

    def reset(self, initial_qpos: np.ndarray, initial_qvel: np.ndarray | None = None) -> None:
        self.batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._qpos[:] = initial_qpos
        self._qvel[:] = 0.0 if initial_qvel is None else initial_qvel
        self._ctrl[:] = 0.0
        self._xfrc[:] = 0.0
        self.batch.forward()

    def rollout(self, thetas: np.ndarray, episodes: episode_lib.Episode, num_ticks: int | None = None,
                recorder: Recorder | None = None, inject: Callable[[int, "NativeBackend"], None] | None = None,
                start: tuple[np.ndarray, np.ndarray, core.Carry, int] | None = None) -> core.RolloutResult:
        """Runs one batch of num_envs rollouts to the end of the episode (or until all have ended).

        thetas: (num_envs, num_params); episodes: a batched Episode with num_envs rows.
        inject: test hook called before each tick (e.g. to corrupt one simulation's state).
        start: (qpos, qvel, carry, first tick) to continue from a saved state instead of the episode's reset
          (num_ticks then counts from that tick).
        """
        env = self.config.env
        num_ticks = env.num_ticks if num_ticks is None else num_ticks
        thetas = jnp.asarray(thetas, jnp.float32)
        if start is None:
            self.reset(np.asarray(self._initial_qpos(episodes), np.float64))
            site_xpos, subtree_com = self._kinematics()
            carry = self._start(thetas, episodes, self._qpos, self._qvel, site_xpos, subtree_com)
            first_tick = 0
        else:
            qpos, qvel, carry, first_tick = start
            self.reset(qpos, qvel)
        pelvis = self.index.layout.pelvis_body
        servo_ids = self.index.servo_ids
        expected_time = 0.0
        for tick in range(first_tick, first_tick + num_ticks):
            if inject is not None:
                inject(tick, self)
            # A simulation that went non-finite, or that MuJoCo reset after a divergence (its clock restarts),
            # is marked diverged by the task and stepped no more.
            finite = (np.isfinite(self._qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1)
                      & (np.abs(self._time - expected_time) < 0.5 * env.physics_dt_s))
            site_xpos, subtree_com = self._kinematics()
            carry, servo, force = self._tick(jnp.asarray(tick), thetas, carry, episodes, self._qpos, self._qvel,
                                             site_xpos, subtree_com, finite)
            alive = np.asarray(carry.alive)
            if recorder is not None:
                recorder(tick, tick * env.control_dt_s, self.batch, carry)
            if not alive.any():
                break
            ids = np.flatnonzero(alive)
            self._ctrl[:, servo_ids] = np.asarray(servo)
            self._xfrc[:, pelvis, :3] = np.asarray(force)
            self.batch.step(ids=ids, nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
            expected_time += env.substeps * env.physics_dt_s
            self._time[~alive] = expected_time  # resting simulations keep the shared clock
        result = self._result(carry)
        diverged = int(np.asarray(result.diverged).sum())
        if diverged:
            self.num_diverged += diverged
            warnings.warn(f"native backend: {diverged} rollout(s) diverged (NaN/inf or reset) and count as falls "
                          f"with the worst return ({self.num_diverged} so far)", RuntimeWarning, stacklevel=2)
        return jax.tree.map(np.asarray, result)

    def evaluate(self, thetas: np.ndarray, keys: jax.Array) -> core.RolloutResult:
        """Rollouts of thetas (N, P) with reset keys (N,); N any multiple of num_envs."""
        thetas = np.asarray(thetas)
        count = thetas.shape[0]
        if count % self.num_envs:
            raise ValueError(f"{count} rollouts do not split into batches of {self.num_envs} simulations")
        episodes = self._episodes(keys)
        results = []
        for start in range(0, count, self.num_envs):
            rows = slice(start, start + self.num_envs)
            results.append(self.rollout(thetas[rows], jax.tree.map(lambda x: x[rows], episodes)))
        return jax.tree.map(lambda *xs: np.concatenate(xs), *results)
