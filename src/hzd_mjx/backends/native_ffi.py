"""MuJoCo called from numba: one MjData per simulation, reached through addresses, and the LLVM intrinsics
the compiled loops (`native_loops`) use to call MuJoCo's C functions and to hand the kernel unmanaged views.

`Simulations` is the native backend's physics container: num_envs MjData of one model (each may step with its
own model of the same sizes), reset and stepped from compiled code (mj_resetData, mj_forward, mj_step2 then
mj_step1). `mujoco_functions` finds the C functions in the library the mujoco package loaded.
docs/native_kernel.md has the design notes.
"""

from __future__ import annotations

import contextlib
import ctypes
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

from hzd_mjx.kernel.core import Sim  # noqa: E402
from hzd_mjx.robot.randomize import same_sizes  # noqa: E402

# Columns of `Simulations.pointers`: the addresses of each simulation's mjData, of its arrays and of the mjModel
# it steps with.
P_DATA, P_QPOS, P_QVEL, P_CTRL, P_XFRC, P_SITE_XPOS, P_SUBTREE_COM, P_MODEL = range(8)
# `Handles.functions`: the addresses of these functions in MuJoCo's library, in this order.
MJ_NAMES = ("mj_step1", "mj_step2", "mj_getState", "mj_resetData", "mj_forward")
MJ_STEP1, MJ_STEP2, MJ_GET_STATE, MJ_RESET_DATA, MJ_FORWARD = range(5)
_MJ_STATE_TIME = int(mujoco.mjtState.mjSTATE_TIME)


def mujoco_functions() -> np.ndarray | None:
    """(5,) uint64: the addresses of `MJ_NAMES` in the library the mujoco package loaded; None where it is
    not found."""
    directory = pathlib.Path(mujoco.__file__).parent
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        for path in sorted(directory.glob(pattern)):
            try:
                library = ctypes.CDLL(str(path))
                return np.array([ctypes.cast(getattr(library, name), ctypes.c_void_p).value
                                 for name in MJ_NAMES], np.uint64)
            except (OSError, AttributeError):
                continue
    return None


class Handles(NamedTuple):
    """`Simulations`' addresses for compiled code: MuJoCo's functions (`MJ_NAMES`), each simulation's data,
    arrays and model (N, `P_*` columns), and the sizes (nq, nv, nu, nsite, nbody)."""

    functions: np.ndarray  # (5,) uint64
    pointers: np.ndarray  # (N, 8) uint64
    sizes: np.ndarray  # (5,) int64


class Simulations:
    """num_envs MjData of one model and the addresses the compiled loops read them through.

    A step is mj_step2 then mj_step1, as `mujoco.batch.Batch.step(stage=mjSTAGE_VEL)` of a persistent batch
    steps (the same bits: a test checks it), so the kinematics the controller reads are those of the current
    state. Each simulation steps with its own model (`models`, column P_MODEL of `pointers`): the nominal
    `model`, or one of the same sizes given to `use_models` (a randomized copy, `robot.randomize`).

    Args:
        model: the nominal model.
        num_envs: how many simulations.
        functions: `mujoco_functions()` (None raises RuntimeError: the library was not found).
    """

    def __init__(self, model: mujoco.MjModel, num_envs: int, functions: np.ndarray | None):
        if functions is None:
            raise RuntimeError("native backend: MuJoCo's library was not found beside the mujoco package")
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

    def handles(self) -> Handles:
        """What the compiled loops reach the simulations through."""
        return Handles(self.functions, self.pointers, self.sizes)

    def reset(self, qpos: np.ndarray, qvel: np.ndarray | None = None, num_threads: int = 0) -> None:
        """Every simulation at qpos (N, nq) and qvel (N, nv; default zero) with zero controls and forces,
        forward dynamics computed (mj_resetData, then mj_forward, as `Batch.reset` and `Batch.forward`)."""
        qpos = np.ascontiguousarray(qpos, np.float64)
        qvel = np.zeros((len(self.datas), self.model.nv)) if qvel is None else np.ascontiguousarray(qvel, np.float64)
        with episode_threads(num_threads):
            _reset(qpos, qvel, self.handles())

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qpos, qvel, site_xpos, subtree_com) of every simulation, stacked (copies)."""
        return tuple(np.stack([getattr(d, name) for d in self.datas])
                     for name in ("qpos", "qvel", "site_xpos", "subtree_com"))

    def step(self, num_ticks: int, substeps: int, num_threads: int = 0) -> None:
        """Physics alone: num_ticks times substeps steps of every simulation with the controls as they are (the
        benchmarks' raw physics), handed out to the threads as the rollouts are."""
        with episode_threads(num_threads) as threads:
            _physics(threads, num_ticks * substeps, self.handles())


@contextlib.contextmanager
def episode_threads(num_threads: int):
    """Runs the parallel loops inside on num_threads numba threads (0, or more than numba has: all); yields
    that number. The loops whose iterations differ in cost (robots fall at different times) run one iteration
    per thread, each taking the simulations one at a time from a shared counter (`take`): numba splits a
    parallel loop into equal, contiguous parts (docs/native_kernel.md)."""
    previous_threads = numba.get_num_threads()
    available = numba.config.NUMBA_NUM_THREADS
    threads = min(num_threads, available) if num_threads > 0 else available
    numba.set_num_threads(threads)
    try:
        yield threads
    finally:
        numba.set_num_threads(previous_threads)


@intrinsic
def as_pointer(typingctx, address):
    """An integer address as a void pointer (for numba.carray)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.voidptr))

    return types.voidptr(address), codegen


@intrinsic
def unmanaged(typingctx, value):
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
def take(typingctx, counter):
    """Atomically counter[0] += 1; returns the value before (the index of the next simulation to run)."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        first = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", first, ir.Constant(ir.IntType(64), 1), "monotonic")

    return types.int64(counter), codegen


@intrinsic
def call(typingctx, function, model, data):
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
def call_get_time(typingctx, function, model, data, out):
    """Calls mj_getState(m, d, out, mjSTATE_TIME) at address `function`: the simulation's time into *out."""
    if not all(isinstance(a, types.Integer) for a in (function, model, data, out)):
        return None

    def codegen(context, builder, signature, args):
        pointer, int32 = context.get_value_type(types.voidptr), ir.IntType(32)
        callee = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [pointer] * 3 + [int32]).as_pointer())
        builder.call(callee, [builder.inttoptr(v, pointer) for v in args[1:]] + [ir.Constant(int32, _MJ_STATE_TIME)])
        return context.get_dummy_value()

    return types.void(function, model, data, out), codegen


@numba.njit(cache=True)
def sim_of(p, sizes):
    """The `kernel.core.Sim` of one MjData's arrays at addresses p (`P_*`), sizes (nq, nv, nu, nsite, nbody)."""
    nq, nv, nu, nsite, nbody = sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
    return Sim(numba.carray(as_pointer(p[P_QPOS]), (nq,), np.float64),
               numba.carray(as_pointer(p[P_QVEL]), (nv,), np.float64),
               numba.carray(as_pointer(p[P_SITE_XPOS]), (nsite, 3), np.float64),
               numba.carray(as_pointer(p[P_SUBTREE_COM]), (nbody, 3), np.float64),
               numba.carray(as_pointer(p[P_CTRL]), (nu,), np.float64),
               numba.carray(as_pointer(p[P_XFRC]), (nbody, 6), np.float64))


@numba.njit(cache=True)
def steps(num_steps, step1, step2, model, data):
    """num_steps physics steps of one simulation: mj_step2, then mj_step1 (addresses step1, step2)."""
    for _ in range(num_steps):
        call(step2, model, data)
        call(step1, model, data)


@numba.njit(cache=True, parallel=True, nogil=True)
def _physics(num_workers, num_steps, handles):
    """num_steps physics steps of every simulation on num_workers threads that take them one at a time."""
    counter = np.zeros(1, np.int64)
    for _ in numba.prange(num_workers):
        _physics_worker(counter, num_steps, handles)


@numba.njit(cache=True)
def _physics_worker(counter, num_steps, handles):
    b = take(counter)
    while b < handles.pointers.shape[0]:
        steps(num_steps, handles.functions[MJ_STEP1], handles.functions[MJ_STEP2], handles.pointers[b, P_MODEL],
              handles.pointers[b, P_DATA])
        b = take(counter)


@numba.njit(cache=True, parallel=True, nogil=True)
def _reset(qpos, qvel, handles):
    """`Simulations.reset`: mj_resetData, the state, mj_forward, for every simulation."""
    for b in numba.prange(handles.pointers.shape[0]):
        _reset_one(qpos[b], qvel[b], handles, handles.pointers[b])


@numba.njit(cache=True)
def _reset_one(qpos, qvel, handles, p):
    call(handles.functions[MJ_RESET_DATA], p[P_MODEL], p[P_DATA])
    sim_qpos = numba.carray(as_pointer(p[P_QPOS]), qpos.shape, np.float64)
    sim_qvel = numba.carray(as_pointer(p[P_QVEL]), qvel.shape, np.float64)
    for i in range(qpos.shape[0]):
        sim_qpos[i] = qpos[i]
    for i in range(qvel.shape[0]):
        sim_qvel[i] = qvel[i]
    call(handles.functions[MJ_FORWARD], p[P_MODEL], p[P_DATA])
