"""The native backend's numba tick: the kernel (`hzd_mjx.kernel`) over a batch, and whole rollouts with
MuJoCo stepped from compiled code.

`NativeBackend(tick="numba")` runs this instead of the jitted, vmapped `task.core.Task.tick`:
`kernel.core.tick_one` per simulation. Two loops run it:
- `Kernel.rollout` (`_rollout`) runs whole episodes: each simulation, taken by the next free thread, ticks
  its controller and steps its own MjData (`Simulations`) through MuJoCo's C functions mj_step2 and
  mj_step1, tick after tick, until its robot falls or the episode ends; nothing returns to Python.
- `Kernel.tick` (`_tick`) runs one tick of every simulation on a `mujoco.batch.Batch`'s arrays (the
  backend's tick-by-tick loop: test hooks, no MuJoCo library found; `play.session`).
The two loops agree with each other to the bit, and with the JAX tick to float32 rounding
(tests/test_native_kernel.py). The controller state lives in two packed arrays per batch, fs (N, FLOAT.size)
and ist (N, INT.size), whose columns are `kernel.state`'s fields; `pack_carry` and `unpack_result` convert
from and to the JAX task's structs. docs/native_kernel.md has the design notes.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import os
import pathlib
from typing import NamedTuple

# numba's OpenMP threads must sleep between ticks, not spin: the physics threads need the cores then. Read
# when the OpenMP runtime loads, at the first parallel call (docs/native_kernel.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import mujoco  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402
from llvmlite import ir  # noqa: E402
from numba import types  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.extending import intrinsic  # noqa: E402

from hzd_mjx.backends.native_carry import pack_carry, unpack_result  # noqa: E402, F401 (the backend's names)
from hzd_mjx.kernel import core as kernel_core  # noqa: E402
from hzd_mjx.kernel import episode as kernel_episode  # noqa: E402
from hzd_mjx.kernel import latency  # noqa: E402
from hzd_mjx.kernel.core import KernelSpec, Sim, make_spec, tick_time  # noqa: E402, F401 (the backend's names)
from hzd_mjx.kernel.episode import Schedules, command_at, command_segment  # noqa: E402, F401
from hzd_mjx.kernel.state import RECORD, R_COLUMNS, SCRATCH, F, I, R  # noqa: E402
from hzd_mjx.robot.randomize import same_sizes  # noqa: E402
from hzd_mjx.task import core  # noqa: E402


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
        return cls(np.zeros((num_envs, capacity, state_size)), np.zeros((num_envs, capacity, RECORD.size)),
                   np.zeros(num_envs, np.int64))


_NO_RECORDING: dict[tuple[int, int], Recording] = {}  # (num_envs, state_size) -> capacity-0 recordings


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
        fs, ist = pack_carry(carry)
        return RolloutState(np.ascontiguousarray(np.asarray(thetas, np.float32)), fs, ist, episode_arrays(episodes))

    def tick(self, state: RolloutState, tick: int, expected_time: float, qpos, qvel, time, site_xpos, subtree_com,
             ctrl, xfrc) -> tuple[np.ndarray, int]:
        """One control tick of every simulation of a batch's arrays (qpos (N, nq), time (N,), ...): updates
        state, writes ctrl and xfrc; returns (alive (N,) bool, how many are alive)."""
        batch = Sim(qpos, qvel, site_xpos, subtree_com, ctrl, xfrc)
        num_alive = _tick(tick, expected_time, time, *self.spec, state.thetas, state.fs, state.ist,
                          Schedules(*state.episode), batch, self.alive, self.scratch)
        return self.alive, num_alive

    def rollout(self, state: RolloutState, sims: "Simulations", first_tick: int, num_ticks, substeps: int,
                physics_dt: float, num_threads: int = 0, start_time: float = 0.0,
                record: Recording | None = None) -> None:
        """Control ticks of every simulation, from first_tick, and the physics between them, in one call: each
        simulation runs its whole episode on one thread (`_rollout`), its data hot in that core's caches.
        num_ticks: one count for all, or (N,) counts per simulation. Updates state; the simulations end where
        their robots fell or their episodes ended. start_time: the simulations' time at first_tick (a finite
        robot's time matches it to half a physics step). record: rows are written into it per tick, up to its
        capacity (None: nothing recorded)."""
        limits = np.ascontiguousarray(np.broadcast_to(np.asarray(num_ticks, np.int64), (self.num_envs,)))
        if record is None:
            key = (self.num_envs, int(sims.sizes[0] + sims.sizes[1]))
            record = _NO_RECORDING.setdefault(key, Recording.empty(self.num_envs, 0, key[1]))
        clock = Clock(int(first_tick), int(substeps), float(physics_dt), float(start_time))
        with _episode_threads(num_threads) as threads:
            _rollout(threads, clock, limits, sims.handles(), *self.spec, state.thetas, state.fs, state.ist,
                     Schedules(*state.episode), record, self.scratch)

    def result(self, state: RolloutState, substeps: int) -> core.RolloutResult:
        return unpack_result(state.fs, state.ist, substeps)


class Clock(NamedTuple):
    """A compiled rollout's timing: its first tick, physics steps per tick, their length s, and the
    simulations' time at the first tick, s."""

    first_tick: int
    substeps: int
    physics_dt: float
    start_time: float


# ---------------------------------------------------------------------------------------------
# MuJoCo called from compiled code: one MjData per simulation, stepped by `_rollout` through the C API.

# Columns of `Simulations.pointers`: the addresses of each simulation's mjData, of its arrays and of the mjModel
# it steps with.
P_DATA, P_QPOS, P_QVEL, P_CTRL, P_XFRC, P_SITE_XPOS, P_SUBTREE_COM, P_MODEL = range(8)
# `Simulations.functions`: the addresses of these functions in MuJoCo's library.
_MJ_NAMES = ("mj_step1", "mj_step2", "mj_getState", "mj_resetData", "mj_forward")
_MJ_STEP1, _MJ_STEP2, _MJ_GET_STATE, _MJ_RESET_DATA, _MJ_FORWARD = range(5)
_MJ_STATE_TIME = int(mujoco.mjtState.mjSTATE_TIME)


def mujoco_functions() -> np.ndarray | None:
    """The addresses of `_MJ_NAMES` in the library the mujoco package loaded, or None
    where it is not found (then `NativeBackend` steps the physics through `mujoco.batch` instead)."""
    directory = pathlib.Path(mujoco.__file__).parent
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        for path in sorted(directory.glob(pattern)):
            try:
                library = ctypes.CDLL(str(path))
                return np.array([ctypes.cast(getattr(library, name), ctypes.c_void_p).value
                                 for name in _MJ_NAMES], np.uint64)
            except (OSError, AttributeError):
                continue
    return None


class Simulations:
    """num_envs MjData of one model and the addresses `_rollout` reads them through. A step is mj_step2 then
    mj_step1, as `mujoco.batch.Batch.step(stage=mjSTAGE_VEL)` of a persistent batch steps (the same bits: a
    test checks it), so the kinematics the controller reads are those of the current state. Each simulation
    steps with its own model (`models`, column P_MODEL of `pointers`): the nominal `model`, or one of the same
    sizes given to `use_models` (a randomized copy, `robot.randomize`)."""

    def __init__(self, model: mujoco.MjModel, num_envs: int, functions: np.ndarray):
        self.model = model
        self.functions = functions
        self.datas = [mujoco.MjData(model) for _ in range(num_envs)]
        self.pointers = np.array([[d._address, d.qpos.ctypes.data, d.qvel.ctypes.data, d.ctrl.ctypes.data,
                                   d.xfrc_applied.ctypes.data, d.site_xpos.ctypes.data, d.subtree_com.ctypes.data,
                                   model._address] for d in self.datas], np.uint64)
        self.sizes = np.array([model.nq, model.nv, model.nu, model.nsite, model.nbody], np.int64)
        self.models = [model] * num_envs  # held here: the compiled loops reach them by address only

    def use_models(self, models: "list[mujoco.MjModel] | None") -> None:
        """Simulation b steps with models[b] from the next reset on (None: every one with the nominal model).
        Each model must have the nominal model's sizes (`robot.randomize.same_sizes`); reset before stepping,
        as the state's derived quantities (kinematics, COM) are the model's."""
        models = [self.model] * len(self.datas) if models is None else list(models)
        if len(models) != len(self.datas):
            raise ValueError(f"simulations: {len(models)} models for {len(self.datas)} simulations")
        if not all(m is self.model or same_sizes(m, self.model) for m in models):
            raise ValueError("simulations: a model's sizes differ from the nominal model's")
        self.models = models
        self.pointers[:, P_MODEL] = [m._address for m in models]

    @property
    def randomized(self) -> bool:
        """Whether any simulation steps with a model other than the nominal one."""
        return any(m is not self.model for m in self.models)

    def handles(self) -> "Handles":
        """What the compiled loops reach the simulations through."""
        return Handles(self.functions, self.pointers, self.sizes)

    def reset(self, qpos: np.ndarray, qvel: np.ndarray | None = None, num_threads: int = 0) -> None:
        """Every simulation at (qpos, qvel) with zero controls and forces, forward dynamics computed
        (mj_resetData, then mj_forward, as `Batch.reset` and `Batch.forward`)."""
        qpos = np.ascontiguousarray(qpos, np.float64)
        qvel = np.zeros((len(self.datas), self.model.nv)) if qvel is None else np.ascontiguousarray(qvel, np.float64)
        with _episode_threads(num_threads):
            _reset(qpos, qvel, self.handles())

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qpos, qvel, site_xpos, subtree_com) of every simulation, stacked (copies)."""
        return tuple(np.stack([getattr(d, name) for d in self.datas])
                     for name in ("qpos", "qvel", "site_xpos", "subtree_com"))

    def step(self, num_ticks: int, substeps: int, num_threads: int = 0) -> None:
        """Physics alone through `_rollout`'s loop: num_ticks times substeps steps of every simulation with the
        controls as they are (the benchmarks' raw physics on this path)."""
        with _episode_threads(num_threads) as threads:
            _physics(threads, num_ticks * substeps, self.handles())


class Handles(NamedTuple):
    """`Simulations`' addresses for compiled code: MuJoCo's functions (`_MJ_NAMES`), each simulation's data,
    arrays and model (N, `P_*` columns), and the sizes (nq, nv, nu, nsite, nbody)."""

    functions: np.ndarray  # (5,) uint64
    pointers: np.ndarray  # (N, 8) uint64
    sizes: np.ndarray  # (5,) int64


@contextlib.contextmanager
def _episode_threads(num_threads: int):
    """Runs the parallel loops inside on num_threads numba threads (0, or more than numba has: all); yields
    that number. The loops whose iterations differ in cost (`_rollout`: robots fall at different times) run
    one iteration per thread, each taking the simulations one at a time from a shared counter (`_take`):
    numba splits a parallel loop into equal, contiguous parts (docs/native_kernel.md)."""
    previous_threads = numba.get_num_threads()
    available = numba.config.NUMBA_NUM_THREADS
    threads = min(num_threads, available) if num_threads > 0 else available
    numba.set_num_threads(threads)
    try:
        yield threads
    finally:
        numba.set_num_threads(previous_threads)


@intrinsic
def _as_pointer(typingctx, address):
    """An integer address as a void pointer (for numba.carray)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))

    return types.voidptr(address), codegen


@intrinsic
def _unmanaged(typingctx, value):
    """value (an array, or a tuple of arrays and scalars) with its arrays' memory-info pointers null: numba's
    reference counting of them, and of every view of them, becomes a null check (docs/native_kernel.md). The
    caller holds value's arrays alive for as long as the result is used; the result must not escape."""
    if not isinstance(value, (types.Array, types.BaseTuple)):
        return None

    def strip(context, builder, typ, val):
        if isinstance(typ, types.Array):
            array = context.make_array(typ)(context, builder, val)
            array.meminfo = cgutils.get_null_value(array.meminfo.type)
            array.parent = cgutils.get_null_value(array.parent.type)
            return array._getvalue()
        if isinstance(typ, types.BaseTuple):
            for i, member in enumerate(typ):
                val = builder.insert_value(val, strip(context, builder, member, builder.extract_value(val, i)), i)
        return val

    def codegen(context, builder, signature, args):
        return strip(context, builder, signature.args[0], args[0])

    return value(value), codegen


@intrinsic
def _take(typingctx, counter):
    """Atomically counter[0] += 1; returns the value before (the index of the next simulation to run)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        first = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", first, ir.Constant(ir.IntType(64), 1), "monotonic")

    return types.int64(counter), codegen


@intrinsic
def _call(typingctx, function, model, data):
    """Calls `void f(const mjModel*, mjData*)` at address `function` (mj_step1, mj_step2)."""
    if not all(isinstance(a, types.Integer) for a in (function, model, data)):
        return None

    def codegen(context, builder, signature, args):
        pointer = context.get_value_type(types.voidptr)
        callee = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [pointer, pointer]).as_pointer())
        builder.call(callee, [builder.inttoptr(args[1], pointer), builder.inttoptr(args[2], pointer)])
        return context.get_dummy_value()

    return types.void(function, model, data), codegen


@intrinsic
def _call_get_time(typingctx, function, model, data, out):
    """Calls mj_getState(m, d, out, mjSTATE_TIME) at address `function`: the simulation's time into *out."""
    if not all(isinstance(a, types.Integer) for a in (function, model, data, out)):
        return None

    def codegen(context, builder, signature, args):
        pointer, int32 = context.get_value_type(types.voidptr), ir.IntType(32)
        callee = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [pointer] * 3 + [int32]).as_pointer())
        builder.call(callee, [builder.inttoptr(v, pointer) for v in args[1:]] + [ir.Constant(int32, _MJ_STATE_TIME)])
        return context.get_dummy_value()

    return types.void(function, model, data, out), codegen


# ---------------------------------------------------------------------------------------------
# The loops. The parallel ones take the spec's two parts (numba's parallel loops take no struct of structs) and
# only hand each simulation to a compiled helper: numba's parallel transforms do not see what the MuJoCo calls
# do to an MjData (reached through addresses), and a call stays in place. The kernel runs on `_unmanaged`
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
    ticks_out[R.command], ticks_out[R.command + 1] = command_at(schedules, tick_time(tick, cfg.control_dt_s))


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
    return kernel_core.tick_one(tick, expected_time, sim_time, *_unmanaged((spec, theta, row, ist, schedules, sim, w)))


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
    b = _take(counter)
    while b < thetas.shape[0]:
        rows = Recording(record.state[b], record.ticks[b], record.length[b:b + 1])
        _episode(clock, num_ticks[b], handles, handles.pointers[b], spec, thetas[b], fs[b], ist[b],
                 kernel_episode.row(schedules, b), rows, scratch[b])
        b = _take(counter)


@numba.njit(cache=True)
def _sim(p, sizes):
    """The `Sim` of one MjData's arrays at addresses p (`P_*`)."""
    nq, nv, nu, nsite, nbody = sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
    return Sim(numba.carray(_as_pointer(p[P_QPOS]), (nq,), np.float64),
               numba.carray(_as_pointer(p[P_QVEL]), (nv,), np.float64),
               numba.carray(_as_pointer(p[P_SITE_XPOS]), (nsite, 3), np.float64),
               numba.carray(_as_pointer(p[P_SUBTREE_COM]), (nbody, 3), np.float64),
               numba.carray(_as_pointer(p[P_CTRL]), (nu,), np.float64),
               numba.carray(_as_pointer(p[P_XFRC]), (nbody, 6), np.float64))


@numba.njit(cache=True)
def _episode(clock, num_ticks, handles, p, spec, theta, row, ist, schedules, record, w):
    """One simulation, tick after tick: `tick_one` on its MjData's arrays (addresses p), a recorded row while
    the recording (this simulation's rows) has room, then `clock.substeps` physics steps (mj_step2,
    mj_step1), with the episode's control latency (`kernel.latency`; its history starts at zero controls), until
    its robot is no longer alive or num_ticks have run. The clock the finite check compares with accumulates as
    `NativeBackend`'s."""
    spec, theta, row, ist, schedules, record, w = _unmanaged((spec, theta, row, ist, schedules, record, w))
    functions, model, data = handles.functions, p[P_MODEL], p[P_DATA]
    servo_ids, latency_steps = spec.tables.servo_ids, int(schedules.latency_steps)
    sim = _sim(p, handles.sizes)
    time = np.zeros(1)  # mj_getState writes the simulation's time here
    history = np.zeros((latency.HISTORY, servo_ids.shape[0], servo_ids.shape[1]))
    expected_time = clock.start_time
    for k in range(num_ticks):
        tick = clock.first_tick + k
        _call_get_time(functions[_MJ_GET_STATE], model, data, time.ctypes.data)
        alive = kernel_core.tick_one(tick, expected_time, time[0], spec, theta, row, ist, schedules, sim, w)
        if k < record.state.shape[0]:
            _record(tick, sim, row, ist, schedules, spec.config, record.state[k], record.ticks[k])
            record.length[0] = k + 1
        if not alive:
            break
        if latency_steps == 0:
            _steps(clock.substeps, functions[_MJ_STEP1], functions[_MJ_STEP2], model, data)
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
        _steps(early, functions[_MJ_STEP1], functions[_MJ_STEP2], model, data)
    latency.apply(servo_ids, history, back, ctrl)
    _steps(substeps - early, functions[_MJ_STEP1], functions[_MJ_STEP2], model, data)


@numba.njit(cache=True)
def _steps(num_steps, step1, step2, model, data):
    for _ in range(num_steps):
        _call(step2, model, data)
        _call(step1, model, data)


@numba.njit(cache=True, parallel=True, nogil=True)
def _physics(num_workers, num_steps, handles):
    """`_rollout` without the controller: num_steps physics steps (mj_step2, mj_step1) of every simulation,
    handed out in the same way."""
    counter = np.zeros(1, np.int64)
    for _ in numba.prange(num_workers):
        _physics_worker(counter, num_steps, handles)


@numba.njit(cache=True)
def _physics_worker(counter, num_steps, handles):
    b = _take(counter)
    while b < handles.pointers.shape[0]:
        _steps(num_steps, handles.functions[_MJ_STEP1], handles.functions[_MJ_STEP2], handles.pointers[b, P_MODEL],
               handles.pointers[b, P_DATA])
        b = _take(counter)


@numba.njit(cache=True, parallel=True, nogil=True)
def _reset(qpos, qvel, handles):
    """`Simulations.reset`: mj_resetData, the state, mj_forward, for every simulation."""
    for b in numba.prange(handles.pointers.shape[0]):
        _reset_one(qpos[b], qvel[b], handles, handles.pointers[b])


@numba.njit(cache=True)
def _reset_one(qpos, qvel, handles, p):
    _call(handles.functions[_MJ_RESET_DATA], p[P_MODEL], p[P_DATA])
    sim_qpos = numba.carray(_as_pointer(p[P_QPOS]), qpos.shape, np.float64)
    sim_qvel = numba.carray(_as_pointer(p[P_QVEL]), qvel.shape, np.float64)
    for i in range(qpos.shape[0]):
        sim_qpos[i] = qpos[i]
    for i in range(qvel.shape[0]):
        sim_qvel[i] = qvel[i]
    _call(handles.functions[_MJ_FORWARD], p[P_MODEL], p[P_DATA])
