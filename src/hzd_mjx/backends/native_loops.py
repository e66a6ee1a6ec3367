"""The numba kernel (`hzd_mjx.kernel`) over a batch: whole rollouts with MuJoCo stepped from compiled code,
with their per-tick recording, and one tick of a batch's arrays.

- `Kernel.rollout` (`_rollout`) runs whole episodes: each simulation, taken by the next free thread, ticks
  its controller and steps its own MjData (`native_ffi.Simulations`) through MuJoCo's C functions mj_step2
  and mj_step1, tick after tick, until its robot falls or the episode ends; nothing returns to Python. The
  native backend trains and evaluates with it.
- `Kernel.tick` (`_tick`) runs one tick of every simulation on arrays the caller steps (`play.session`, and
  the tests' tick-by-tick comparison with the JAX tick).

The controller state lives in two packed arrays per batch, fs (N, FLOAT.size) and ist (N, INT.size), whose
columns are `kernel.state`'s fields; `native_rows` converts them from and to the JAX task's structs.
docs/native_kernel.md has the design notes.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numba
import numpy as np

from hzd_mjx.backends import native_ffi as ffi
from hzd_mjx.backends import native_rows
from hzd_mjx.kernel import core as kernel_core
from hzd_mjx.kernel import episode as kernel_episode
from hzd_mjx.kernel import latency
from hzd_mjx.kernel.core import KernelSpec, Sim, make_spec, tick_time  # noqa: F401 (play.session's names)
from hzd_mjx.kernel.episode import Schedules, command_at, command_segment  # noqa: F401
from hzd_mjx.kernel.state import RECORD, R_COLUMNS, SCRATCH, F, I, R
from hzd_mjx.task import core

episode_arrays = kernel_episode.schedules  # a batched Episode's `Schedules`


@dataclasses.dataclass
class RolloutState:
    """One rollout's arrays in the kernel's layout."""

    thetas: np.ndarray  # (N, P) float32
    fs: np.ndarray  # (N, FLOAT.size) float64
    ist: np.ndarray  # (N, INT.size) int64
    episode: tuple[np.ndarray, ...]  # `episode_arrays` (any tuple of its arrays in its order)


class Recording(NamedTuple):
    """Preallocated per-tick records of a rollout (`Kernel.rollout(record=...)`), one row per control tick a
    simulation ran, the tick its robot fell included. Row k of simulation b is tick first_tick + k: the state
    the controller read (before that tick's physics) and what the tick decided (`RECORD`'s fields)."""

    state: np.ndarray  # (N, T, nq + nv) float64: qpos then qvel
    ticks: np.ndarray  # (N, T, RECORD.size) float64
    length: np.ndarray  # (N,) int64 rows written

    @classmethod
    def empty(cls, num_envs: int, capacity: int, state_size: int) -> "Recording":
        """Room for capacity rows of num_envs simulations whose state is state_size (nq + nv) long."""
        return cls(np.zeros((num_envs, capacity, state_size)), np.zeros((num_envs, capacity, RECORD.size)),
                   np.zeros(num_envs, np.int64))


_NO_RECORDING: dict[tuple[int, int], Recording] = {}  # (num_envs, state_size) -> capacity-0 recordings


class Clock(NamedTuple):
    """A compiled rollout's timing: its first tick, physics steps per tick, their length s, and the
    simulations' time at the first tick, s."""

    first_tick: int
    substeps: int
    physics_dt: float
    start_time: float


@dataclasses.dataclass
class Kernel:
    """The compiled tick for num_envs simulations with the constants of `spec`, and its scratch rows."""

    spec: KernelSpec
    num_envs: int

    def __post_init__(self) -> None:
        self.alive = np.zeros(self.num_envs, bool)
        self.scratch = np.zeros((self.num_envs, SCRATCH.size))

    def start(self, thetas, carry: core.Carry, episodes) -> RolloutState:
        """The packed state of a rollout that starts from the JAX task's carry (`core.Task.start`)."""
        fs, ist = native_rows.pack_carry(carry)
        return self.resume(thetas, fs, ist, episodes)

    def resume(self, thetas, fs: np.ndarray, ist: np.ndarray, episodes) -> RolloutState:
        """The packed state of a rollout that goes on from rows fs (N, FLOAT.size) and ist (N, INT.size)."""
        return RolloutState(np.ascontiguousarray(np.asarray(thetas, np.float32)), fs, ist, episode_arrays(episodes))

    def tick(self, state: RolloutState, tick: int, expected_time: float, sim: Sim,
             sim_time: np.ndarray) -> tuple[np.ndarray, int]:
        """One control tick of every simulation of a batch's arrays.

        Args:
            state: updated in place.
            tick: the tick's index; expected_time: the clock the finite check expects, s.
            sim: (N, ...) arrays (`kernel.core.Sim`): ctrl and xfrc are written.
            sim_time: (N,) the simulations' clocks, s.

        Returns:
            (alive (N,) bool, how many are alive).
        """
        num_alive = _tick(tick, expected_time, sim_time, *self.spec, state.thetas, state.fs, state.ist,
                          Schedules(*state.episode), sim, self.alive, self.scratch)
        return self.alive, num_alive

    def rollout(self, state: RolloutState, sims: ffi.Simulations, clock: Clock, num_ticks, num_threads: int = 0,
                record: Recording | None = None) -> None:
        """Control ticks of every simulation and the physics between them, in one call: each simulation runs
        its whole episode on one thread (`_rollout`), its data hot in that core's caches.

        Args:
            state: updated in place.
            sims: the simulations; they end where their robots fell or their episodes ended.
            clock: the first tick, the physics steps per tick and their length, the simulations' time at the
                first tick (a finite robot's time matches it to half a physics step).
            num_ticks: one count for all, or (N,) counts per simulation.
            num_threads: 0 = all of numba's.
            record: rows are written into it per tick, up to its capacity (None: nothing recorded).
        """
        limits = np.ascontiguousarray(np.broadcast_to(np.asarray(num_ticks, np.int64), (self.num_envs,)))
        if record is None:
            key = (self.num_envs, int(sims.sizes[0] + sims.sizes[1]))
            record = _NO_RECORDING.setdefault(key, Recording.empty(self.num_envs, 0, key[1]))
        clock = Clock(int(clock.first_tick), int(clock.substeps), float(clock.physics_dt), float(clock.start_time))
        with ffi.episode_threads(num_threads) as threads:
            _rollout(threads, clock, limits, sims.handles(), *self.spec, state.thetas, state.fs, state.ist,
                     Schedules(*state.episode), record, self.scratch)

    def result(self, state: RolloutState, substeps: int) -> core.RolloutResult:
        """`core.Task.result` of the state (NumPy arrays)."""
        return native_rows.unpack_result(state.fs, state.ist, substeps)


# ---------------------------------------------------------------------------------------------
# The loops. The parallel ones take the spec's two parts (numba's parallel loops take no struct of structs) and
# only hand each simulation to a compiled helper: numba's parallel transforms do not see what the MuJoCo calls
# do to an MjData (reached through addresses), and a call stays in place. The kernel runs on `ffi.unmanaged`
# views of its arrays (docs/native_kernel.md).


@numba.njit(cache=True)
def _record(tick, sim, row, ist, schedules, cfg, state_out, ticks_out):
    """One `Recording` row: the state the tick read, and its outcome (`RECORD`)."""
    nq = sim.qpos.shape[0]
    state_out[:nq] = sim.qpos
    state_out[nq:nq + sim.qvel.shape[0]] = sim.qvel
    ticks_out[R.alive] = ist[I.alive]
    ticks_out[R.stance] = ist[I.stance]
    ticks_out[R.step_start_time_s] = row[F.step_start_time_s]
    ticks_out[R_COLUMNS.force] = sim.xfrc[cfg.pelvis_body, :3]
    ticks_out[R.command], ticks_out[R.command + 1], ticks_out[R.command + 2] = command_at(
        schedules, tick_time(tick, cfg.control_dt_s))


@numba.njit(cache=True, parallel=True)
def _tick(tick, expected_time, sim_time, config, tables, thetas, fs, ist, schedules, batch, alive_out, scratch):
    """`kernel.core.tick_one` for every simulation of a batch (`Sim` of (N, ...) arrays, sim_time (N,));
    returns how many are alive."""
    num_alive = 0
    for b in numba.prange(thetas.shape[0]):
        alive = _tick_sim(tick, expected_time, sim_time[b], KernelSpec(config, tables), thetas[b], fs[b], ist[b],
                          kernel_episode.row(schedules, b), Sim(batch.qpos[b], batch.qvel[b], batch.site_xpos[b],
                                                                batch.subtree_com[b], batch.ctrl[b], batch.xfrc[b]),
                          scratch[b])
        alive_out[b] = alive
        if alive:
            num_alive += 1
    return num_alive


@numba.njit(cache=True)
def _tick_sim(tick, expected_time, sim_time, spec, theta, row, ist, schedules, sim, w):
    """`tick_one` on unmanaged views of one simulation's arrays."""
    return kernel_core.tick_one(tick, expected_time, sim_time, *ffi.unmanaged((spec, theta, row, ist, schedules, sim, w)))


@numba.njit(cache=True, parallel=True, nogil=True)
def _rollout(num_workers, clock, num_ticks, handles, config, tables, thetas, fs, ist, schedules, record, scratch):
    """Whole episodes (`_episode`) on num_workers threads, one loop iteration each, that take the simulations
    one at a time (`_worker`), so that a thread whose robots fell early runs more of the others."""
    counter = np.zeros(1, np.int64)
    for _ in numba.prange(num_workers):
        _worker(counter, clock, num_ticks, handles, KernelSpec(config, tables), thetas, fs, ist, schedules, record,
                scratch)


@numba.njit(cache=True)
def _worker(counter, clock, num_ticks, handles, spec, thetas, fs, ist, schedules, record, scratch):
    """One thread of `_rollout`: the episode of the next simulation nobody has taken, until none is left."""
    b = ffi.take(counter)
    while b < thetas.shape[0]:
        rows = Recording(record.state[b], record.ticks[b], record.length[b:b + 1])
        _episode(clock, num_ticks[b], handles, handles.pointers[b], spec, thetas[b], fs[b], ist[b],
                 kernel_episode.row(schedules, b), rows, scratch[b])
        b = ffi.take(counter)


@numba.njit(cache=True)
def _episode(clock, num_ticks, handles, p, spec, theta, row, ist, schedules, record, w):
    """One simulation, tick after tick: `tick_one` on its MjData's arrays (addresses p), a recorded row while
    the recording (this simulation's rows) has room, then `clock.substeps` physics steps (mj_step2,
    mj_step1), with the episode's control latency (`kernel.latency`; its history starts at zero controls), until
    its robot is no longer alive or num_ticks have run. The clock the finite check compares with accumulates
    one tick's physics time per tick."""
    spec, theta, row, ist, schedules, record, w = ffi.unmanaged((spec, theta, row, ist, schedules, record, w))
    functions, model, data = handles.functions, p[ffi.P_MODEL], p[ffi.P_DATA]
    servo_ids, latency_steps = spec.tables.servo_ids, int(schedules.latency_steps)
    sim = ffi.sim_of(p, handles.sizes)
    time = np.zeros(1)  # mj_getState writes the simulation's time here
    history = np.zeros((latency.HISTORY, servo_ids.shape[0], servo_ids.shape[1]))
    expected_time = clock.start_time
    for k in range(num_ticks):
        tick = clock.first_tick + k
        ffi.call_get_time(functions[ffi.MJ_GET_STATE], model, data, time.ctypes.data)
        alive = kernel_core.tick_one(tick, expected_time, time[0], spec, theta, row, ist, schedules, sim, w)
        if k < record.state.shape[0]:
            _record(tick, sim, row, ist, schedules, spec.config, record.state[k], record.ticks[k])
            record.length[0] = k + 1
        if not alive:
            break
        if latency_steps == 0:
            ffi.steps(clock.substeps, functions[ffi.MJ_STEP1], functions[ffi.MJ_STEP2], model, data)
        else:
            _delayed_steps(clock.substeps, latency_steps, servo_ids, sim.ctrl, history, functions, model, data)
        expected_time += clock.substeps * clock.physics_dt


@numba.njit(cache=True)
def _delayed_steps(substeps, latency_steps, servo_ids, ctrl, history, functions, model, data):
    """A tick's physics steps with its servo controls (in ctrl) delayed by latency_steps physics steps: history
    (`latency.HISTORY`, 3, 10) the controls of the ticks before, updated."""
    back, early = latency.split(latency_steps, substeps)
    latency.record(servo_ids, ctrl, history)
    if early > 0:
        latency.apply(servo_ids, history, back + 1, ctrl)
        ffi.steps(early, functions[ffi.MJ_STEP1], functions[ffi.MJ_STEP2], model, data)
    latency.apply(servo_ids, history, back, ctrl)
    ffi.steps(substeps - early, functions[ffi.MJ_STEP1], functions[ffi.MJ_STEP2], model, data)
