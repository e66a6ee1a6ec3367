"""Native MuJoCo backend for CPUs: the task's control tick between MuJoCo's physics steps, on all cores.

Per control tick: read the simulations' qpos/qvel (and the kinematics computed by the previous step), run
the controller, write the servo controls and push forces, then step only the simulations still alive for
`substeps` physics steps. The PD law runs inside MuJoCo at every physics step (`robot.cassie.add_pd_actuators`),
so the controller runs once per control tick, not per step.

Two implementations of the tick (`tick`, the config's `train.native_tick`): "jax", the task's own tick
(`task.core.Task.tick`, jitted and vmapped), the reference; "numba", `native_kernel`, the same equations
compiled, which agree with the JAX tick to float32 rounding (tests/test_native_kernel.py).

Three rollout loops, one per mode that has a user (`rollout` picks one):
- `_run_plain`: the JAX tick on the `mujoco.batch.Batch`, tick after tick. Runs with tick="jax" and for every
  rollout given a recorder (evaluation, tests), which reads the JAX task's carry.
- `_run_compiled`: with tick="numba" and `compiled=True` (the default), a whole rollout in one compiled call
  (`native_kernel.Kernel.rollout`): each simulation has its own MjData and runs its episode on one of the
  threads, controller and physics in turn (MuJoCo's mj_step2 and mj_step1 called from numba). It steps the
  physics as `Batch.step` does, to the bit (a test checks it). Training with the numba tick runs it;
  `run_recorded` (evaluation) runs the same compiled loop with a per-tick recording.
- `_run_kernel`: the numba tick on the batch, tick after tick (one compiled call over the simulations, then
  `Batch.step`). Runs with `compiled=False` (the tests' and benchmarks' tick-by-tick reference), where
  MuJoCo's library is not found, and for a numba rollout given an inject hook, which sees the batch between
  ticks.

The public tick-level interface (`episodes`, `initial_qpos`, `reset`, `qpos`, `qvel`, `time`, `kinematics`,
`initial_carry`, `layers`, `finite`, `jax_tick`, `apply`, `controls`, `step`; `kernel` and `sims` for the
numba tick) is what `_run_plain` is made of: tests and benchmarks drive rollouts tick by tick through it.
Arrays are (num_envs, ...), one row per simulation; SI units (m, rad, s, N, N m).

Domain randomization (`env.randomize`): the backend draws a pool of randomized models (`pool`,
`robot.randomize.make_pool`, seeded by train.seed) and `evaluate` gives each episode one, chosen by its key
(`model_slots`); the numba tick's compiled rollouts step each simulation with its own model (`use_models`). The
other loops step the batch's one model, so randomization needs the compiled rollouts. Off (the default),
every simulation steps the nominal model, bit for bit as before. The episodes' control latency
(`task.latency`) splits a tick's physics steps, which only the compiled rollouts do; their observation noise
(`task.noise`) is the tick's, on every loop.

The policy's parameters are split into their layers once per rollout (`layers`) and flattened again inside
the jitted tick, where XLA folds the flatten with the policy's own unravel: the tick then reads each
member's weights in place instead of copying them out of the flat vector. Same values, same bits.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import mujoco
import mujoco.batch

from hzd_mjx.backends import common
from hzd_mjx.config import NATIVE_TICKS, Config, ConfigError
from hzd_mjx.robot import randomize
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
    tick: str = "jax"  # 'jax': the jitted task tick; 'numba': `native_kernel`
    compiled: bool = True  # numba tick: whole rollouts in one compiled call (see above); False: tick by tick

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

        def tick(tick_index, layers, carry, episodes, qpos, qvel, site_xpos, subtree_com, finite):
            thetas = jax.vmap(lambda tree: ravel_pytree(tree)[0])(layers)  # folded away by XLA, see above
            robots = observe(tick_index, qpos, qvel, site_xpos, subtree_com)
            carry, servo, force = jax.vmap(task.tick)(thetas, carry, robots, episodes, finite)
            return carry, servo, force

        self._episodes = jax.jit(lambda keys: common.batch_episodes(task, keys))
        self._initial_qpos = jax.jit(lambda episodes: common.batch_initial_qpos(index, episodes))
        self._start = common.make_batch_start(task, index, dt)
        self._tick = jax.jit(tick)
        self._layers = jax.jit(jax.vmap(task.policy.unravel))
        self._result = jax.jit(jax.vmap(task.result))
        if self.tick not in NATIVE_TICKS:
            raise ValueError(f"native backend: tick must be 'jax' or 'numba', got {self.tick!r}")
        self._kernel = None
        self._sims = None  # numba tick: the simulations its compiled rollout steps (native_kernel.Simulations)
        if self.tick == "numba":
            from hzd_mjx.backends import native_kernel

            self._kernel = native_kernel.Kernel(native_kernel.make_spec(task, self.index.servo_ids), self.num_envs)
            functions = native_kernel.mujoco_functions() if self.compiled else None
            if self.compiled and functions is None:
                warnings.warn("native backend: MuJoCo's library was not found beside the mujoco package; the numba "
                              "tick runs tick by tick with mujoco.batch (slower)", RuntimeWarning, stacklevel=2)
            elif functions is not None:
                self._sims = native_kernel.Simulations(self.model, self.num_envs, functions)
        self._pool = self._make_pool()

    def _make_pool(self) -> tuple[randomize.Randomized, ...]:
        """`env.randomize`'s pool of randomized models (empty when nothing is randomized), seeded by train.seed."""
        ranges = self.config.env.randomize
        if ranges.latency_enabled and self._sims is None:
            raise ConfigError("config: env.randomize.latency_s: needs the numba tick's compiled rollouts "
                              "(train.native_tick=numba and MuJoCo's library beside the mujoco package)")
        if not ranges.models_enabled:
            return ()
        if self._sims is None:
            raise ConfigError("config: env.randomize: needs the numba tick's compiled rollouts (train.native_tick=numba "
                              "and MuJoCo's library beside the mujoco package); this backend steps one model")
        slot = jax.jit(functools.partial(common.batch_model_slots, num_models=ranges.num_models))
        self._model_slots = lambda keys: np.asarray(slot(keys))
        return common.make_pool(self.config, self.model)

    # -----------------------------------------------------------------------------------------
    # The tick-level interface: a rollout of the batch driven tick by tick (`_run_plain` is made of it).
    # N = num_envs, P = the policy's parameter count; the batch's arrays are float64.

    def episodes(self, keys: jax.Array) -> episode_lib.Episode:
        """The episodes (schedules of commands and pushes) of reset keys (N,): a batched Episode of N rows. The
        same key gives the same episode on every backend."""
        return self._episodes(keys)

    def initial_qpos(self, episodes: episode_lib.Episode) -> np.ndarray:
        """(N, nq) float64: the reset poses of a batched Episode (free joint: position m, unit quaternion;
        joints rad)."""
        return np.asarray(self._initial_qpos(episodes), np.float64)

    def reset(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        """Every simulation of the batch at qpos (N, nq) and qvel (N, nv; m/s, rad/s; default zero), clock 0,
        zero controls and forces, the forward dynamics computed (kinematics included)."""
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
        """The batched task carry of tick 0 (`core.Task.start`) for thetas (N, P) and the episodes, on the robots
        the batch holds now (call `reset` first)."""
        return self._start(jnp.asarray(thetas, jnp.float32), episodes, self._qpos, self._qvel, *self.kinematics())

    def layers(self, thetas: np.ndarray) -> Any:
        """The policy parameters thetas (N, P) split into the policy's layers (a pytree of (N, ...) arrays), as
        `jax_tick` takes them: split once per rollout."""
        return self._layers(jnp.asarray(thetas, jnp.float32))

    def finite(self, expected_time: float) -> np.ndarray:
        """(N,) bool: the simulation's qpos and qvel are finite and its clock reads expected_time (s, within half
        a physics step; MuJoCo restarts the clock of a simulation it reset after a divergence). False marks the
        simulation diverged at the next tick, and it is stepped no more."""
        return (np.isfinite(self._qpos).all(axis=1) & np.isfinite(self._qvel).all(axis=1)
                & (np.abs(self._time - expected_time) < 0.5 * self.config.env.physics_dt_s))

    def jax_tick(self, tick: int, layers: Any, carry: core.Carry, episodes: episode_lib.Episode,
                 finite: np.ndarray) -> tuple[core.Carry, jax.Array, jax.Array]:
        """One control tick of the JAX task (`core.Task.tick`, jitted and vmapped) on the robots the batch holds
        now, at time tick * control_dt_s: (carry, servo (N, 3, 10) float32, force (N, 3) float32 N). Nothing is
        written to the batch (see `apply`). layers: from `layers`; finite: from `finite`."""
        site_xpos, subtree_com = self.kinematics()
        return self._tick(jnp.asarray(tick), layers, carry, episodes, self._qpos, self._qvel, site_xpos,
                          subtree_com, finite)

    def apply(self, servo: np.ndarray, force: np.ndarray) -> None:
        """Writes the controls the simulations hold until the next tick: servo (N, 3, 10), the ctrl of the PD
        servos (`common.ModelIndex.servo_ids`: rows u0 in N m, -kp in N m/rad, -kd in N m s/rad, one column per
        motor joint), and force (N, 3), the push on the pelvis (N, world frame, `xfrc_applied[pelvis, :3]`)."""
        self._ctrl[:, self.index.servo_ids] = servo
        self._xfrc[:, self.index.layout.pelvis_body, :3] = force

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        """(servo (N, 3, 10), force (N, 3)): copies of the controls the batch holds, as `apply` takes them."""
        return self._ctrl[:, self.index.servo_ids], self._xfrc[:, self.index.layout.pelvis_body, :3].copy()

    def step(self, alive: np.ndarray, expected_time: float, all_alive: bool | None = None) -> float:
        """Steps the simulations where alive (N,) bool is set for one control period (`substeps` physics steps)
        and returns the new expected time (s); the others keep the shared clock without being stepped.
        all_alive: alive.all(), where the caller has it already."""
        env = self.config.env
        all_alive = bool(alive.all()) if all_alive is None else all_alive
        if all_alive:  # the whole batch, as raw physics steps it
            self.batch.step(nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        else:
            ids = np.flatnonzero(alive)
            if ids.size:
                self.batch.step(ids=ids, nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        expected_time += env.substeps * env.physics_dt_s
        if not all_alive:
            self._time[~alive] = expected_time  # resting simulations keep the shared clock
        return expected_time

    @property
    def pool(self) -> tuple[randomize.Randomized, ...]:
        """`env.randomize`'s randomized models and their drawn values (`robot.randomize.make_pool`, seeded by
        train.seed); empty when nothing is randomized. `evaluate` gives each episode one (`model_slots`)."""
        return self._pool

    def model_slots(self, keys: jax.Array) -> np.ndarray:
        """(N,) int: the pool model of each reset key's episode (`task.episode.model_slot`); zeros without a pool."""
        if not self._pool:
            return np.zeros(len(keys), np.int64)
        return self._model_slots(keys)

    def use_models(self, models: "list[mujoco.MjModel] | None") -> None:
        """The numba tick's compiled rollouts step simulation b with models[b] (num_envs models of the nominal
        model's sizes, e.g. `pool` models) until the next call; None: the nominal model everywhere. A rollout
        that runs tick by tick (a recorder or inject hook) steps the nominal batch and refuses other models."""
        if self._sims is None:
            raise RuntimeError("native backend: use_models needs tick='numba' with MuJoCo's library found")
        self._sims.use_models(models)

    @property
    def kernel(self) -> Any:
        """The numba tick (`native_kernel.Kernel`) with tick="numba"; None with the JAX tick."""
        return self._kernel

    @property
    def sims(self) -> Any:
        """The simulations the numba tick's compiled rollout steps (`native_kernel.Simulations`, one MjData each,
        apart from the batch); None with the JAX tick or where MuJoCo's library was not found."""
        return self._sims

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
            qpos, qvel, carry, first_tick = self.initial_qpos(episodes), None, None, 0
        else:
            qpos, qvel, carry, first_tick = start
        ticks = range(first_tick, first_tick + num_ticks)
        if self._sims is not None and recorder is None and inject is None:  # the numba tick's compiled rollout
            self._sims.reset(qpos, qvel, self.batch.nthread)
            if carry is None:
                carry = self._start(thetas, episodes, *self._sims.arrays())
            return self._finish(self._run_compiled(thetas, carry, episodes, ticks))
        if self._sims is not None and self._sims.randomized:
            raise RuntimeError("native backend: a rollout with a recorder or inject hook steps the nominal model; "
                               "call use_models(None) first")
        if np.any(np.asarray(episodes.latency_steps) != 0):
            raise RuntimeError("native backend: control latency needs the numba tick's compiled rollouts (no recorder "
                               "or inject hook); this loop steps whole ticks")
        self.reset(qpos, qvel)
        if carry is None:
            carry = self.initial_carry(thetas, episodes)
        if self._kernel is not None and recorder is None:
            return self._finish(self._run_kernel(thetas, carry, episodes, ticks, inject))
        carry = self._run_plain(self.layers(thetas), carry, episodes, ticks, recorder, inject)
        return self._finish(jax.tree.map(np.asarray, self._result(carry)))

    def run_recorded(self, thetas: np.ndarray, episodes: episode_lib.Episode, num_ticks, capacity: int = 0,
                     start: "KernelStart | None" = None) -> "KernelRun":
        """The numba tick's compiled rollout (`tick="numba"`), each simulation for its own number of ticks,
        with a per-tick `native_kernel.Recording` of up to `capacity` rows per simulation.

        thetas: (num_envs, P); episodes: a batched Episode; num_ticks: () or (num_envs,) ints.
        start: continue from a saved state (a `KernelRun`'s `end`) instead of the episode's reset.
        Returns the results, the recording (None for capacity 0) and where every simulation ended.
        """
        from hzd_mjx.backends import native_kernel

        if self._sims is None:
            raise RuntimeError("native backend: run_recorded needs tick='numba' with MuJoCo's library found")
        thetas = jnp.asarray(thetas, jnp.float32)
        if start is None:
            qpos, qvel, first_tick = self.initial_qpos(episodes), None, 0
            self._sims.reset(qpos, qvel, self.batch.nthread)
            state = self._kernel.start(thetas, self._start(thetas, episodes, *self._sims.arrays()), episodes)
        else:
            self._sims.reset(start.qpos, start.qvel, self.batch.nthread)
            state = native_kernel.RolloutState(np.ascontiguousarray(np.asarray(thetas, np.float32)), start.fs.copy(),
                                               start.ist.copy(), native_kernel.episode_arrays(episodes))
            ticks = np.unique(np.asarray(start.tick))
            if ticks.size != 1:
                raise ValueError("native backend: run_recorded starts every simulation at one tick")
            first_tick = int(ticks[0])
        recording = (native_kernel.Recording.empty(self.num_envs, capacity, self.model.nq + self.model.nv)
                     if capacity > 0 else None)
        env = self.config.env
        self._kernel.rollout(state, self._sims, first_tick, num_ticks, env.substeps, env.physics_dt_s,
                             self.batch.nthread, record=recording)
        qpos, qvel, _, _ = self._sims.arrays()
        next_tick = first_tick + np.broadcast_to(np.asarray(num_ticks, np.int64), (self.num_envs,))
        next_tick = int(next_tick[0]) if np.all(next_tick == next_tick[0]) else next_tick
        return KernelRun(self._finish(self._kernel.result(state, env.substeps)), recording,
                         KernelStart(qpos, qvel, state.fs.copy(), state.ist.copy(), next_tick))

    def _finish(self, result: core.RolloutResult) -> core.RolloutResult:
        diverged = int(np.asarray(result.diverged).sum())
        if diverged:
            self.num_diverged += diverged
            warnings.warn(f"native backend: {diverged} rollout(s) diverged (NaN/inf or reset) and count as falls "
                          f"with the worst return ({self.num_diverged} so far)", RuntimeWarning, stacklevel=3)
        return result

    # -----------------------------------------------------------------------------------------
    def _run_plain(self, layers, carry: core.Carry, episodes, ticks: range, recorder: Recorder | None,
                   inject: Callable[[int, "NativeBackend"], None] | None) -> core.Carry:
        """The JAX tick on the whole batch, then the physics, tick after tick."""
        expected_time = 0.0
        for tick in ticks:
            if inject is not None:
                inject(tick, self)
            finite = self.finite(expected_time)
            carry, servo, force = self.jax_tick(tick, layers, carry, episodes, finite)
            alive = np.asarray(carry.alive)
            if recorder is not None:
                recorder(tick, tick * self.config.env.control_dt_s, self.batch, carry)
            if not alive.any():
                break
            self.apply(np.asarray(servo), np.asarray(force))
            expected_time = self.step(alive, expected_time)
        return carry

    def _run_kernel(self, thetas, carry: core.Carry, episodes, ticks: range,
                    inject: Callable[[int, "NativeBackend"], None] | None) -> core.RolloutResult:
        """The plain loop with `native_kernel`'s tick: it reads the batch's arrays and writes the controls in place."""
        state = self._kernel.start(thetas, carry, episodes)
        expected_time = 0.0
        for tick in ticks:
            if inject is not None:
                inject(tick, self)
            site_xpos, subtree_com = self.kinematics()  # copies, taken after the last step
            alive, num_alive = self._kernel.tick(state, tick, expected_time, self._qpos, self._qvel, self._time,
                                                 site_xpos, subtree_com, self._ctrl, self._xfrc)
            if not num_alive:
                break
            expected_time = self.step(alive, expected_time, num_alive == self.num_envs)
        return self._kernel.result(state, self.config.env.substeps)

    def _run_compiled(self, thetas, carry: core.Carry, episodes, ticks: range) -> core.RolloutResult:
        """The whole rollout in one compiled call (`native_kernel.Kernel.rollout`): each simulation runs its
        episode on one thread, controller and physics in turn. Same states, controls and results as
        `_run_kernel`, bit for bit; the batch's state is not touched."""
        state = self._kernel.start(thetas, carry, episodes)
        env = self.config.env
        self._kernel.rollout(state, self._sims, ticks.start, len(ticks), env.substeps, env.physics_dt_s,
                             self.batch.nthread)
        return self._kernel.result(state, env.substeps)

    def evaluate(self, thetas: np.ndarray, keys: jax.Array) -> core.RolloutResult:
        """Rollouts of thetas (N, P) with reset keys (N,); N any multiple of num_envs. With `env.randomize`, the
        episode of key i walks on pool model `model_slots(keys)[i]`."""
        thetas = np.asarray(thetas)
        count = thetas.shape[0]
        if count % self.num_envs:
            raise ValueError(f"{count} rollouts do not split into batches of {self.num_envs} simulations")
        episodes = self._episodes(keys)
        slots = self.model_slots(keys)
        results = []
        for start in range(0, count, self.num_envs):
            rows = slice(start, start + self.num_envs)
            if self._pool:
                self.use_models([self._pool[slot].model for slot in slots[rows]])
            results.append(self.rollout(thetas[rows], jax.tree.map(lambda x: x[rows], episodes)))
        return jax.tree.map(lambda *xs: np.concatenate(xs), *results)


@dataclasses.dataclass(frozen=True)
class KernelStart:
    """A state of the numba kernel's simulations to continue from (`NativeBackend.run_recorded`)."""

    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    fs: np.ndarray  # (N, FLOAT.size) the controller's float state
    ist: np.ndarray  # (N, INT.size) its int state
    tick: Any  # the next tick's index (a robot that fell stays where it fell): an int, or (N,) ints where
    #            the simulations were given different numbers of ticks

    def rows(self, index) -> "KernelStart":
        """The simulations at `index` (e.g. np.zeros(m, int) repeats simulation 0 m times)."""
        tick = self.tick if np.ndim(self.tick) == 0 else np.asarray(self.tick)[index]
        return KernelStart(self.qpos[index], self.qvel[index], self.fs[index], self.ist[index], tick)


@dataclasses.dataclass(frozen=True)
class KernelRun:
    """What `NativeBackend.run_recorded` returns."""

    result: core.RolloutResult
    recording: Any  # native_kernel.Recording or None
    end: KernelStart  # every simulation where it stopped: its state after the last tick's physics
