"""Native MuJoCo backend for CPUs: the task's control tick between MuJoCo's physics steps, on all cores.

With the JAX tick, on a `mujoco.batch.Batch`, per control tick: read the batch's live qpos/qvel (and the
kinematics computed by the previous step), run the jitted, vmapped `Task.tick` on the simulations, write
the servo controls and push forces, then step only the simulations still alive for `substeps` physics
steps. The PD law runs inside MuJoCo at every physics step (`robot.cassie.add_pd_actuators`), so the
controller runs once per control tick, not per step.

Two implementations of the tick (`tick`, the config's `train.native_tick`): "jax", the task's own tick
(`task.core.Task.tick`, jitted and vmapped), the reference; "numba", `native_kernel`, the same equations
compiled, which agree with the JAX tick to float32 rounding (tests/test_native_kernel.py). With the numba tick
a whole rollout is one compiled call (`compiled=True`, the default): each simulation has its own MjData and
runs its episode on one of the threads, controller and physics in turn (MuJoCo's mj_step2 and mj_step1
called from the compiled loop), so the data of the simulation a core is on stays in that core's caches and
Python is not visited per tick. It steps the physics as `Batch.step` does, to the bit (a test checks it).
`compiled=False` runs the numba tick tick by tick on the batch instead (one compiled loop over the
simulations, then `Batch.step`), as does a rollout with an inject hook. A recorder (evaluation, tests) needs
the JAX task's carry, so a rollout with one always runs the JAX tick. benchmarks/RESULTS.md has the rates.

Pipelining (`pipeline=True`, off by default; four or more simulations): the batch is split into two halves
and the controller of one half runs on a worker thread while `Batch.step` (which releases the GIL) steps
the other half, so that idle cores can run the controller during the physics. Every simulation sees the
same states, controls and ticks as in the plain loop, and the results are bit-identical to it (a test
checks this; a half of ONE simulation is not: XLA compiles a batch of one differently, and a reward term
then differs in its last bit, hence the minimum of four). The plain loop runs when a recorder or an inject
hook is given, which see the whole batch. On the shared 2-core machine this project is measured on, the
pipeline costs more CPU per step than it hides (a second controller call per tick, thread hand-offs), so
it is off by default: benchmarks/RESULTS.md has the figures.

The policy's parameters are split into their layers once per rollout (`policy.unravel`, vmapped) and
flattened again inside the jitted tick, where XLA folds the flatten with the policy's own unravel: the
tick then reads each member's weights in place instead of copying them out of the flat vector (for 256
members and 5069 parameters, that copy cost more than the network itself). Same values, same bits.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import warnings
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import mujoco
import mujoco.batch

from hzd_mjx.backends import common
from hzd_mjx.config import NATIVE_TICKS, Config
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
    pipeline: bool = False  # overlap the controller of one half-batch with the physics of the other (see above)
    tick: str = "jax"  # 'jax': the jitted task tick; 'numba': `native_kernel` (then `pipeline` is not used)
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
        self._worker: concurrent.futures.ThreadPoolExecutor | None = None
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
            qpos, qvel, carry, first_tick = np.asarray(self._initial_qpos(episodes), np.float64), None, None, 0
        else:
            qpos, qvel, carry, first_tick = start
        ticks = range(first_tick, first_tick + num_ticks)
        if self._sims is not None and recorder is None and inject is None:  # the numba tick's compiled rollout
            self._sims.reset(qpos, qvel, self.batch.nthread)
            if carry is None:
                carry = self._start(thetas, episodes, *self._sims.arrays())
            return self._finish(self._run_compiled(thetas, carry, episodes, ticks))
        self.reset(qpos, qvel)
        if carry is None:
            carry = self._start(thetas, episodes, self._qpos, self._qvel, *self._kinematics())
        if self._kernel is not None and recorder is None:
            return self._finish(self._run_kernel(thetas, carry, episodes, ticks, inject))
        layers = self._layers(thetas)
        if self.pipeline and self.num_envs >= 4 and recorder is None and inject is None:
            carry = self._run_pipelined(layers, carry, episodes, ticks)
        else:
            carry = self._run_plain(layers, carry, episodes, ticks, recorder, inject)
        return self._finish(jax.tree.map(np.asarray, self._result(carry)))

    def run_recorded(self, thetas: np.ndarray, episodes: episode_lib.Episode, num_ticks, capacity: int = 0,
                     start: "KernelStart | None" = None) -> "KernelRun":
        """The numba tick's compiled rollout (`tick="numba"`), each simulation for its own number of ticks,
        with a per-tick `native_kernel.Recording` of up to `capacity` rows per simulation.

        thetas: (num_envs, P); episodes: a batched Episode; num_ticks: () or (num_envs,) ints.
        start: continue from a saved state (a `KernelRun`'s `resume_from`) instead of the episode's reset.
        Returns the results, the recording (None for capacity 0) and where every simulation ended.
        """
        from hzd_mjx.backends import native_kernel

        if self._sims is None:
            raise RuntimeError("native backend: run_recorded needs tick='numba' with MuJoCo's library found")
        thetas = jnp.asarray(thetas, jnp.float32)
        if start is None:
            qpos, qvel, first_tick = np.asarray(self._initial_qpos(episodes), np.float64), None, 0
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
    def _finite(self, rows: slice, expected_time: float) -> np.ndarray:
        """A simulation that went non-finite, or that MuJoCo reset after a divergence (its clock restarts),
        is marked diverged by the task and stepped no more."""
        return (np.isfinite(self._qpos[rows]).all(axis=1) & np.isfinite(self._qvel[rows]).all(axis=1)
                & (np.abs(self._time[rows] - expected_time) < 0.5 * self.config.env.physics_dt_s))

    def _apply(self, rows: slice, servo: np.ndarray, force: np.ndarray) -> None:
        self._ctrl[rows][:, self.index.servo_ids] = servo
        self._xfrc[rows, self.index.layout.pelvis_body, :3] = force

    def _step(self, rows: slice, alive: np.ndarray, expected_time: float, all_alive: bool | None = None) -> float:
        """Steps the live simulations of rows for one control period; returns the new expected time."""
        env = self.config.env
        all_alive = bool(alive.all()) if all_alive is None else all_alive
        if all_alive and rows.start == 0 and rows.stop == self.num_envs:  # the whole batch, as raw physics steps it
            self.batch.step(nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        else:
            ids = rows.start + np.flatnonzero(alive)
            if ids.size:
                self.batch.step(ids=ids, nstep=env.substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        expected_time += env.substeps * env.physics_dt_s
        if not all_alive:
            self._time[rows][~alive] = expected_time  # resting simulations keep the shared clock
        return expected_time

    def _run_plain(self, layers, carry: core.Carry, episodes, ticks: range, recorder: Recorder | None,
                   inject: Callable[[int, "NativeBackend"], None] | None) -> core.Carry:
        """The controller on the whole batch, then the physics, tick after tick."""
        everyone = slice(0, self.num_envs)
        expected_time = 0.0
        for tick in ticks:
            if inject is not None:
                inject(tick, self)
            finite = self._finite(everyone, expected_time)
            site_xpos, subtree_com = self._kinematics()
            carry, servo, force = self._tick(jnp.asarray(tick), layers, carry, episodes, self._qpos, self._qvel,
                                             site_xpos, subtree_com, finite)
            alive = np.asarray(carry.alive)
            if recorder is not None:
                recorder(tick, tick * self.config.env.control_dt_s, self.batch, carry)
            if not alive.any():
                break
            self._apply(everyone, np.asarray(servo), np.asarray(force))
            expected_time = self._step(everyone, alive, expected_time)
        return carry

    def _run_kernel(self, thetas, carry: core.Carry, episodes, ticks: range,
                    inject: Callable[[int, "NativeBackend"], None] | None) -> core.RolloutResult:
        """The plain loop with `native_kernel`'s tick: it reads the batch's arrays and writes the controls in place."""
        everyone = slice(0, self.num_envs)
        state = self._kernel.start(thetas, carry, episodes)
        expected_time = 0.0
        for tick in ticks:
            if inject is not None:
                inject(tick, self)
            site_xpos, subtree_com = self._kinematics()  # copies, taken after the last step
            alive, num_alive = self._kernel.tick(state, tick, expected_time, self._qpos, self._qvel, self._time,
                                                 site_xpos, subtree_com, self._ctrl, self._xfrc)
            if not num_alive:
                break
            expected_time = self._step(everyone, alive, expected_time, num_alive == self.num_envs)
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

    def _run_pipelined(self, layers, carry: core.Carry, episodes, ticks: range) -> core.Carry:
        """Two half-batches in lockstep: half B's controller runs on the worker thread while half A steps,
        then A's controller while B steps. Each half sees exactly the plain loop's sequence."""
        if self._worker is None:
            self._worker = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="hzd-native-tick")
        middle = self.num_envs // 2
        halves = [_Half(rows, jax.tree.map(lambda x: x[rows], layers), jax.tree.map(lambda x: x[rows], carry),
                        jax.tree.map(lambda x: x[rows], episodes))
                  for rows in (slice(0, middle), slice(middle, self.num_envs))]

        def launch(half: _Half, tick: int) -> concurrent.futures.Future:
            # Copies of the half's inputs, taken before the other half's step can touch the batch.
            rows = half.rows
            site_xpos, subtree_com = self._kinematics()
            inputs = (np.asarray(self._qpos[rows], np.float32), np.asarray(self._qvel[rows], np.float32),
                      np.asarray(site_xpos[rows], np.float32), np.asarray(subtree_com[rows], np.float32),
                      self._finite(rows, half.expected_time))
            return self._worker.submit(self._tick_to_host, tick, half.layers, half.carry, half.episodes, *inputs)

        def finish(half: _Half, future: concurrent.futures.Future) -> None:
            half.carry, half.alive, servo, force = future.result()
            half.ticked = True
            self._apply(half.rows, servo, force)

        def step(half: _Half) -> None:
            if half.ticked:
                half.expected_time = self._step(half.rows, half.alive, half.expected_time)

        first, second = halves
        ticks = list(ticks)
        if ticks:
            finish(first, launch(first, ticks[0]))
        for i, tick in enumerate(ticks):
            # A half whose simulations have all ended is neither ticked nor stepped again: its totals are final.
            pending = launch(second, tick) if second.alive.any() else None
            step(first)
            if pending is not None:
                finish(second, pending)
            if i + 1 < len(ticks) and first.alive.any():
                pending = launch(first, ticks[i + 1])
            else:
                pending = None
            step(second)
            if pending is not None:
                finish(first, pending)
            if not (first.alive.any() or second.alive.any()):
                break
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), first.carry, second.carry)

    def _tick_to_host(self, tick: int, layers, carry: core.Carry, episodes, *inputs) -> tuple[Any, ...]:
        carry, servo, force = self._tick(jnp.asarray(tick), layers, carry, episodes, *inputs)
        return carry, np.asarray(carry.alive), np.asarray(servo), np.asarray(force)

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


@dataclasses.dataclass(frozen=True)
class KernelStart:
    """A state of the numba kernel's simulations to continue from (`NativeBackend.run_recorded`)."""

    qpos: np.ndarray  # (N, nq)
    qvel: np.ndarray  # (N, nv)
    fs: np.ndarray  # (N, native_kernel.F_SIZE) the controller's float state
    ist: np.ndarray  # (N, native_kernel.I_SIZE) its int state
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


@dataclasses.dataclass
class _Half:
    """One half of a pipelined batch: its rows and its rollout state."""

    rows: slice
    layers: Any
    carry: core.Carry
    episodes: episode_lib.Episode
    alive: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(1, bool))  # until the first tick
    ticked: bool = False  # has controls from at least one tick
    expected_time: float = 0.0
