"""The walking task's control tick for the native batch, compiled with numba, and whole rollouts around it.

`NativeBackend(tick="numba")` calls this instead of the jitted, vmapped `task.core.Task.tick`: the same
equations in the same order (observation, Eq. 15 termination, the HZD controller, the PD torque the reward
scores, the reward terms and totals, servo controls and push forces), `_tick_one` per simulation. Why: at
the native batch sizes the XLA tick is about 100 small kernels with a fixed cost of about 0.3 ms per call and
about 2 us per simulation on one core, which leaves the physics threads waiting for 25 to 40 % of the time
(benchmarks/RESULTS.md).

Two loops run it. `Kernel.rollout` (`_rollout`) runs whole episodes: each simulation, taken by the next
free thread, ticks its controller and steps its own MjData (`Simulations`) through
MuJoCo's C functions mj_step2 and mj_step1, called from the compiled code, tick after tick until its robot
falls or the episode ends. Nothing returns to Python during a rollout, and the simulation a core is on
keeps its data in that core's caches. `Kernel.tick` (`_tick`) runs one tick of every simulation of a
`mujoco.batch.Batch`'s arrays, for the backend's tick-by-tick loop (test hooks, no library found).

It computes in float64 (the policy network in float32, as the JAX one), the JAX tick in float32, so the two
agree to float32 rounding per tick, not bit for bit (tests/test_native_kernel.py checks every output and
the rollout totals); the two loops agree with each other to the bit. The controller state lives in two
packed arrays (the F_* and I_* columns below); `pack_carry` and `unpack_result` convert from and to the JAX
task's structs.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import math
import os
import pathlib

# numba's OpenMP threads must sleep between ticks, not spin: the physics threads need the cores then (spinning
# made the physics 2x slower on 2 cores). Read when the OpenMP runtime loads, at the first parallel call.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import mujoco
import numba  # noqa: E402
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from hzd_mjx.config import Config
from hzd_mjx.hzd import symmetry
from hzd_mjx.hzd.params import NUM_ALPHA_OUTPUTS, NUM_FREE_COEFFS, NUM_KD, NUM_KFP, output_bounds
from hzd_mjx.hzd.policy import MIRROR_SIGNS, Policy, dense_layers, input_ranges
from hzd_mjx.task import core
from hzd_mjx.task import reward as reward_lib

# Columns of the float state (num_envs, F_SIZE), float64.
F_STEP_START_T = 0
F_START_Q = 1  # 10
F_MIRROR_Q = 11  # 10
F_VSUM = 21  # 2
F_ESUM = 23  # 2
F_NSAMPLES = 25
F_AVG_V = 26  # 2
F_AVG_E = 28  # 2
F_AVG_V_PREV = 30  # 2
F_MID_V = 32  # 2
F_MID_V_PREV = 34  # 2
F_FOOT_OFFSET = 36  # 2
F_TOTAL = 38
F_TERMS = 39  # 10
F_SIZE = 49
# Columns of the int state (num_envs, I_SIZE), int64.
I_STANCE, I_STEP_COUNT, I_MID_CAPTURED, I_ALIVE, I_NUM_TICKS, I_DIVERGED, I_SIZE = range(7)

# Scalars of the configuration, float64 vector `fconst`.
(C_DT, C_PHYSICS_DT, C_STEP_TIME, C_TOUCHDOWN_HEIGHT, C_WIDTH_LEAK, C_LEAN_LEAK, C_RAMP, C_ANKLE_OFFSET,
 C_MAX_ANGLE, C_HEIGHT_LOW, C_HEIGHT_HIGH, C_MIN_FOOT_DISTANCE, C_VX_SCALE, C_VY_SCALE, C_HEIGHT_SCALE,
 C_HEIGHT_TARGET, C_TORQUE_SCALE, C_COM_SCALE, C_ORIENTATION_SCALE, C_ANGVEL_SCALE, C_FOOT_DISTANCE_TARGET,
 C_FOOT_DISTANCE_SCALE, C_STEP_VELOCITY_SCALE, C_ALIVE_BONUS, C_SIZE) = range(25)
# Flags and indices, int64 vector `iconst`.
(K_TOUCHDOWN_SWAP, K_NOMINAL, K_LEAK, K_STEP_MEANS, K_MIRROR_OBS, K_PELVIS_BODY, K_SIZE) = range(7)

_L = symmetry.NUM_LEG_MOTORS  # 5
_NUM_LEG_JOINTS = len(symmetry.LEG_JOINTS)  # 7
_MOTORS = np.array(symmetry.MOTOR_IN_JOINTS, np.int64)
_CHAIN = np.array([symmetry.LEG_JOINTS.index(j) for j in ("hip-pitch", "knee", "shin", "tarsus")], np.int64)
_FLIP = np.asarray(symmetry.MIRROR_SIGNS, np.float64)  # per leg motor: roll and yaw flip
_OBS_SIGNS = np.asarray(MIRROR_SIGNS, np.float64)
_BINOM5 = np.array([math.comb(5, k) for k in range(6)], np.float64)
_BINOM4 = np.array([math.comb(4, k) for k in range(5)], np.float64)
_MAX_WIDTH = 64  # units of the widest layer the network's activations hold (Config.check enforces it)


@dataclasses.dataclass(frozen=True)
class KernelSpec:
    """Everything constant the kernel reads: the configuration's scalars and flags, the model's indices."""

    fconst: np.ndarray  # (C_SIZE,) float64
    iconst: np.ndarray  # (K_SIZE,) int64
    joint_qpos: np.ndarray  # (14,) int64
    joint_qvel: np.ndarray  # (14,) int64
    foot_sites: np.ndarray  # (2,) int64
    servo_ids: np.ndarray  # (3, 10) int64
    torque_limit: np.ndarray  # (10,)
    kp: np.ndarray  # (10,) cfg.kp on both legs
    input_low: np.ndarray  # (12,)
    input_range: np.ndarray  # (12,)
    output_low: np.ndarray  # (45,)
    output_range: np.ndarray  # (45,)
    weights: np.ndarray  # (10,) the task's reward weights, core.TASK_TERMS order
    layer_sizes: np.ndarray  # (num_layers + 1,) int64
    bias_offset: np.ndarray  # (num_layers,) int64, into the flat parameters
    kernel_offset: np.ndarray  # (num_layers,) int64, (n_in, n_out) row-major


def make_spec(task: core.Task, servo_ids: np.ndarray) -> KernelSpec:
    """The kernel's constants for `task` on a model with these servo actuator ids (3, 10)."""
    cfg: Config = task.config
    env, ctl, rew = cfg.env, cfg.controller, cfg.reward
    fconst = np.zeros(C_SIZE)
    fconst[[C_DT, C_PHYSICS_DT, C_STEP_TIME, C_TOUCHDOWN_HEIGHT, C_WIDTH_LEAK, C_LEAN_LEAK, C_RAMP, C_ANKLE_OFFSET]] = (
        env.control_dt_s, env.physics_dt_s, ctl.step_time_s, ctl.touchdown_height_m, ctl.width_leak, ctl.lean_leak,
        ctl.foot_placement_ramp, ctl.ankle_offset_rad)
    fconst[[C_MAX_ANGLE, C_HEIGHT_LOW, C_HEIGHT_HIGH, C_MIN_FOOT_DISTANCE]] = (
        env.max_abs_angle_rad, *env.pelvis_height_range_m, env.min_foot_distance_m)
    fconst[C_VX_SCALE:C_SIZE] = (
        rew.vx_scale, rew.vy_scale, rew.height_scale, rew.height_target_m, rew.torque_scale, rew.com_scale,
        rew.orientation_scale, rew.angvel_scale, rew.foot_distance_target_m, rew.foot_distance_scale,
        rew.step_velocity_scale, rew.alive_bonus)
    hidden = tuple(cfg.policy.hidden_sizes)
    if max(hidden, default=0) > _MAX_WIDTH:  # Config.check says so first, naming the key
        raise ValueError(f"native numba tick: policy.hidden_sizes {hidden} exceed {_MAX_WIDTH} units per layer")
    iconst = np.array([ctl.touchdown_swap, ctl.step_end_posture == "nominal", bool(ctl.width_leak or ctl.lean_leak),
                       ctl.lateral_derivative == "step_means", cfg.policy.mirror_observation, task.layout.pelvis_body],
                      np.int64)
    bias_offset, kernel_offset = _layer_offsets(task.policy)
    low, high = input_ranges(cfg.policy)
    out_low, out_high = output_bounds(ctl)
    return KernelSpec(
        fconst=fconst, iconst=iconst,
        joint_qpos=np.asarray(task.layout.joint_qpos, np.int64),
        joint_qvel=np.asarray(task.layout.joint_qvel, np.int64),
        foot_sites=np.asarray(task.layout.foot_sites, np.int64), servo_ids=np.ascontiguousarray(servo_ids, np.int64),
        torque_limit=np.asarray(task.layout.motor_torque_limit, np.float64),
        kp=np.tile(np.asarray(ctl.kp, np.float64), 2), input_low=low, input_range=high - low,
        output_low=out_low, output_range=out_high - out_low,
        weights=np.asarray(reward_lib.weight_vector(rew, core.TASK_TERMS), np.float64),
        layer_sizes=np.array([task.policy.num_inputs, *hidden, task.policy.num_outputs], np.int64),
        bias_offset=bias_offset, kernel_offset=kernel_offset,
    )


def _layer_offsets(policy: Policy) -> tuple[np.ndarray, np.ndarray]:
    """Where each Dense layer's bias and kernel start in the flat parameter vector (`policy.unravel`)."""
    layers = dense_layers(policy.unravel(np.arange(policy.num_params, dtype=np.float64)))
    bias = np.array([int(layer["bias"][0]) for layer in layers], np.int64)
    kernel = np.array([int(layer["kernel"][0, 0]) for layer in layers], np.int64)
    for i, (layer, k) in enumerate(zip(layers, kernel)):  # row-major and contiguous, as the kernel reads them
        expected = k + np.arange(layer["kernel"].size).reshape(layer["kernel"].shape)
        if not np.array_equal(np.asarray(layer["kernel"], np.int64), expected):
            raise RuntimeError(f"native numba tick: layer Dense_{i}'s kernel is not row-major in the flat parameters")
    return bias, kernel


# ---------------------------------------------------------------------------------------------
# Conversions from and to the JAX task's structs (once per rollout).


def pack_carry(carry: core.Carry) -> tuple[np.ndarray, np.ndarray]:
    """A batched `core.Carry` -> (float state (N, F_SIZE), int state (N, I_SIZE))."""
    c = carry.controller
    n = np.asarray(carry.alive).shape[0]
    fs = np.zeros((n, F_SIZE))
    columns = [(F_STEP_START_T, c.step_start_time_s), (F_START_Q, c.step_start_q), (F_MIRROR_Q, c.step_mirror_q),
               (F_VSUM, c.velocity_sum), (F_ESUM, c.error_sum), (F_NSAMPLES, c.num_samples),
               (F_AVG_V, c.avg_velocity), (F_AVG_E, c.avg_error), (F_AVG_V_PREV, c.avg_velocity_prev),
               (F_MID_V, c.mid_velocity), (F_MID_V_PREV, c.mid_velocity_prev), (F_FOOT_OFFSET, c.foot_offset),
               (F_TOTAL, carry.total), (F_TERMS, carry.terms)]
    for start, value in columns:
        value = np.asarray(value, np.float64).reshape(n, -1)
        fs[:, start:start + value.shape[1]] = value
    ist = np.stack([np.asarray(x).astype(np.int64) for x in (c.stance, c.step_count, c.mid_captured, carry.alive,
                                                             carry.num_ticks, carry.diverged)], axis=1)
    return fs, np.ascontiguousarray(ist)


def unpack_result(fs: np.ndarray, ist: np.ndarray, substeps: int) -> core.RolloutResult:
    """`core.Task.result` of the packed state, as NumPy arrays."""
    diverged = ist[:, I_DIVERGED].astype(bool)
    num_ticks = ist[:, I_NUM_TICKS].astype(np.int32)
    ticks = np.maximum(num_ticks, 1).astype(np.float32)
    return core.RolloutResult(
        total_return=np.where(diverged, core.WORST_RETURN, fs[:, F_TOTAL]).astype(np.float32),
        length_steps=(num_ticks * substeps).astype(np.int32),
        terms=(fs[:, F_TERMS:F_TERMS + 10] / ticks[:, None]).astype(np.float32),
        diverged=diverged,
    )


def episode_arrays(episodes) -> tuple[np.ndarray, ...]:
    """(command_t_s, command, push_t_s, push_duration_s, push_force_N) of a batched Episode, float64."""
    return tuple(np.ascontiguousarray(np.asarray(x, np.float64)) for x in (
        episodes.command_t_s, episodes.command, episodes.push_t_s, episodes.push_duration_s, episodes.push_force_N))


@dataclasses.dataclass
class RolloutState:
    """One rollout's arrays in the kernel's layout."""

    thetas: np.ndarray  # (N, P) float32
    fs: np.ndarray  # (N, F_SIZE) float64
    ist: np.ndarray  # (N, I_SIZE) int64
    episode: tuple[np.ndarray, ...]  # `episode_arrays`


# Columns of a recording's per-tick controller rows (`Recording.ticks`), float64.
R_ALIVE, R_STANCE, R_STEP_START_T, R_FORCE, R_COMMAND, R_SIZE = 0, 1, 2, 3, 6, 8  # R_FORCE: 3, R_COMMAND: 2


@dataclasses.dataclass
class Recording:
    """Preallocated per-tick records of a rollout (`Kernel.rollout(record=...)`), one row per control tick a
    simulation ran, the tick its robot fell included. Row k of simulation b is tick first_tick + k: the state
    the controller read (before that tick's physics) and what the tick decided."""

    state: np.ndarray  # (N, T, nq + nv) float64: qpos then qvel
    ticks: np.ndarray  # (N, T, R_SIZE) float64: alive (0/1), stance (symmetry.LEFT/RIGHT, after the swap),
    #                    the step's start time s (float32 clock), applied pelvis force N (3), command m/s (2)
    length: np.ndarray  # (N,) int64 rows written

    @classmethod
    def empty(cls, num_envs: int, capacity: int, state_size: int) -> "Recording":
        return cls(np.zeros((num_envs, capacity, state_size)), np.zeros((num_envs, capacity, R_SIZE)),
                   np.zeros(num_envs, np.int64))


_NO_RECORDING: dict[tuple[int, int], Recording] = {}  # (num_envs, state_size) -> capacity-0 recordings


@dataclasses.dataclass
class Kernel:
    """The compiled tick for num_envs simulations with the constants of `spec`, and its scratch space."""

    spec: KernelSpec
    num_envs: int

    def __post_init__(self) -> None:
        self.alive = np.zeros(self.num_envs, bool)
        self.scratch = np.zeros((self.num_envs, SCRATCH))

    def start(self, thetas, carry: core.Carry, episodes) -> RolloutState:
        """The packed state of a rollout that starts from the JAX task's carry (`core.Task.start`)."""
        fs, ist = pack_carry(carry)
        return RolloutState(np.ascontiguousarray(np.asarray(thetas, np.float32)), fs, ist, episode_arrays(episodes))

    def tick(self, state: RolloutState, tick: int, expected_time: float, qpos, qvel, time, site_xpos, subtree_com,
             ctrl, xfrc) -> tuple[np.ndarray, int]:
        """One control tick of every simulation: updates state, writes ctrl and xfrc; returns (alive (N,) bool,
        how many are alive)."""
        spec = self.spec
        num_alive = _tick(
            tick, expected_time, state.thetas, state.fs, state.ist, *state.episode, qpos, qvel, time, site_xpos,
            subtree_com, ctrl, xfrc, self.alive, self.scratch, spec.fconst, spec.iconst, spec.joint_qpos,
            spec.joint_qvel, spec.foot_sites, spec.servo_ids, spec.torque_limit, spec.kp, spec.input_low,
            spec.input_range, spec.output_low, spec.output_range, spec.weights, spec.layer_sizes, spec.bias_offset,
            spec.kernel_offset)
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
        spec = self.spec
        limits = np.ascontiguousarray(np.broadcast_to(np.asarray(num_ticks, np.int64), (self.num_envs,)))
        if record is None:
            key = (self.num_envs, int(sims.sizes[0] + sims.sizes[1]))
            record = _NO_RECORDING.setdefault(key, Recording.empty(self.num_envs, 0, key[1]))
        with _episode_threads(num_threads) as threads:
            _rollout(threads, first_tick, limits, substeps, physics_dt, start_time, sims.functions,
                     sims.model_address, sims.pointers, sims.sizes, state.thetas, state.fs, state.ist, *state.episode,
                     record.state, record.ticks, record.length, self.scratch, spec.fconst, spec.iconst,
                     spec.joint_qpos, spec.joint_qvel, spec.foot_sites, spec.servo_ids, spec.torque_limit, spec.kp,
                     spec.input_low, spec.input_range, spec.output_low, spec.output_range, spec.weights,
                     spec.layer_sizes, spec.bias_offset, spec.kernel_offset)

    def result(self, state: RolloutState, substeps: int) -> core.RolloutResult:
        return unpack_result(state.fs, state.ist, substeps)


SCRATCH = 181  # float64 scratch per simulation


# ---------------------------------------------------------------------------------------------
# MuJoCo called from compiled code: one MjData per simulation, stepped by `_rollout` through the C API.

# Columns of `Simulations.pointers`: the addresses of each simulation's mjData and of its arrays.
P_DATA, P_QPOS, P_QVEL, P_CTRL, P_XFRC, P_SITE_XPOS, P_SUBTREE_COM = range(7)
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
    test checks it), so the kinematics the controller reads are those of the current state."""

    def __init__(self, model: mujoco.MjModel, num_envs: int, functions: np.ndarray):
        self.model = model
        self.functions = functions
        self.model_address = np.uint64(model._address)
        self.datas = [mujoco.MjData(model) for _ in range(num_envs)]
        self.pointers = np.array([[d._address, d.qpos.ctypes.data, d.qvel.ctypes.data, d.ctrl.ctypes.data,
                                   d.xfrc_applied.ctypes.data, d.site_xpos.ctypes.data, d.subtree_com.ctypes.data]
                                  for d in self.datas], np.uint64)
        self.sizes = np.array([model.nq, model.nv, model.nu, model.nsite, model.nbody], np.int64)

    def reset(self, qpos: np.ndarray, qvel: np.ndarray | None = None, num_threads: int = 0) -> None:
        """Every simulation at (qpos, qvel) with zero controls and forces, forward dynamics computed
        (mj_resetData, then mj_forward, as `Batch.reset` and `Batch.forward`)."""
        qpos = np.ascontiguousarray(qpos, np.float64)
        qvel = np.zeros((len(self.datas), self.model.nv)) if qvel is None else np.ascontiguousarray(qvel, np.float64)
        with _episode_threads(num_threads):
            _reset(qpos, qvel, self.functions, self.model_address, self.pointers)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qpos, qvel, site_xpos, subtree_com) of every simulation, stacked (copies)."""
        return tuple(np.stack([getattr(d, name) for d in self.datas])
                     for name in ("qpos", "qvel", "site_xpos", "subtree_com"))

    def step(self, num_ticks: int, substeps: int, num_threads: int = 0) -> None:
        """Physics alone through `_rollout`'s loop: num_ticks times substeps steps of every simulation with the
        controls as they are (the benchmarks' raw physics on this path)."""
        with _episode_threads(num_threads) as threads:
            _physics(threads, num_ticks * substeps, self.functions, self.model_address, self.pointers)


@contextlib.contextmanager
def _episode_threads(num_threads: int):
    """Runs the parallel loops inside on num_threads numba threads (0, or more than numba has: all); yields
    that number. numba splits a parallel loop into equal, contiguous parts, one per thread, whatever
    `numba.set_parallel_chunksize` says (seen with the omp and workqueue layers), so the loops whose
    iterations differ in cost (`_rollout`: robots fall at different times) run one iteration per thread,
    each taking the simulations one at a time from a shared counter (`_take`)."""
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
# The kernel.


@numba.njit(cache=True, inline="always")
def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


@numba.njit(cache=True, inline="always")
def _clip(x: float, low: float, high: float) -> float:
    return min(max(x, low), high)


@numba.njit(cache=True)
def _mlp(theta, obs, out, layer_sizes, bias_offset, kernel_offset):
    """The policy network (float32): ReLU layers, sigmoid outputs; obs (n_in,) float64 -> out (n_out,) float64.
    (Local activations and weight-row slices let LLVM vectorise the inner loop: twice as fast as scratch rows.)"""
    x = np.zeros(_MAX_WIDTH, np.float32)
    y = np.zeros(_MAX_WIDTH, np.float32)
    num_layers = layer_sizes.shape[0] - 1
    for i in range(layer_sizes[0]):
        x[i] = np.float32(obs[i])
    for layer in range(num_layers):
        n_in, n_out = layer_sizes[layer], layer_sizes[layer + 1]
        b0, k0 = bias_offset[layer], kernel_offset[layer]
        y[:n_out] = theta[b0:b0 + n_out]
        for i in range(n_in):
            xi = x[i]
            weights = theta[k0 + i * n_out:k0 + (i + 1) * n_out]
            for j in range(n_out):
                y[j] += xi * weights[j]
        if layer < num_layers - 1:
            for j in range(n_out):
                x[j] = max(y[j], np.float32(0.0))
        else:
            for j in range(n_out):
                out[j] = 1.0 / (1.0 + math.exp(-float(y[j])))


@numba.njit(cache=True, inline="always")
def _to_role(q, stance, role):
    """`symmetry.joints_to_role`: motor joints (10,) -> role coordinates (8,)."""
    for j in range(4):
        if stance == 1:  # right stance
            role[j], role[4 + j] = q[_L + j], q[j]
        else:
            role[j], role[4 + j] = _FLIP[j] * q[j], _FLIP[j] * q[_L + j]


@numba.njit(cache=True)
def _tick_one(tick, expected_time, theta, row, ist, cmd_t, cmd, push_t, push_dur, push_f, qpos, qvel, sim_time,
              site_xpos, subtree_com, ctrl, xfrc, w, fc, ic, joint_qpos, joint_qvel, foot_sites, servo_ids,
              torque_limit, kp_base, input_low, input_range, output_low, output_range, weights, layer_sizes,
              bias_offset, kernel_offset):
    """One simulation's control tick: its rows of the state, the episode and MuJoCo's arrays (qpos (nq,), site_xpos
    (nsite, 3), ctrl (nu,), xfrc (nbody, 6), ...) and its scratch row w. Updates row and ist, writes ctrl and xfrc;
    returns whether the robot is alive."""
    dt, t_step = fc[C_DT], fc[C_STEP_TIME]
    pelvis = ic[K_PELVIS_BODY]
    jq, jdq = w[0:14], w[14:28]
    q, dq = w[28:38], w[38:48]
    role, role2 = w[48:56], w[56:64]
    alpha = w[64:112]  # (8, 6) row-major: role r, coefficient k at 6 r + k
    raw, outputs = w[112:124], w[124:169]  # policy inputs (12), decoded outputs (45)
    terms = w[48:58]  # the reward terms, after role and role2 are done with

    # ---- The backend's finite check; a diverged or ended robot is not computed (the JAX tick computes it
    # on zeros, task.core._sanitise, and discards it). Kinematics are read as nan_to_num does.
    finite = abs(sim_time - expected_time) < 0.5 * fc[C_PHYSICS_DT]
    for i in range(qpos.shape[0]):
        finite = finite and math.isfinite(qpos[i])
    for i in range(qvel.shape[0]):
        finite = finite and math.isfinite(qvel[i])
    diverged = ist[I_DIVERGED] != 0 or not finite
    ist[I_DIVERGED] = 1 if diverged else 0
    was_alive = ist[I_ALIVE] != 0
    if not was_alive or diverged:  # nothing of this simulation counts any more: zero controls
        ist[I_ALIVE] = 0
        for r in range(3):
            for j in range(10):
                ctrl[servo_ids[r, j]] = 0.0
        for j in range(3):
            xfrc[pelvis, j] = 0.0
        return False
    t = tick_time(tick, dt)
    pz = qpos[2]
    qw, qx, qy, qz = qpos[3], qpos[4], qpos[5], qpos[6]
    lvx, lvy = qvel[0], qvel[1]
    wx, wy, wz = qvel[3], qvel[4], qvel[5]
    for k in range(14):
        jq[k] = qpos[joint_qpos[k]]
        jdq[k] = qvel[joint_qvel[k]]
    for k in range(10):
        q[k] = jq[_MOTORS[k]]
        dq[k] = jdq[_MOTORS[k]]
    s0, s1 = foot_sites[0], foot_sites[1]
    f0x, f0y, f0z = _finite(site_xpos[s0, 0]), _finite(site_xpos[s0, 1]), _finite(site_xpos[s0, 2])
    f1x, f1y, f1z = _finite(site_xpos[s1, 0]), _finite(site_xpos[s1, 1]), _finite(site_xpos[s1, 2])
    comx, comy = _finite(subtree_com[pelvis, 0]), _finite(subtree_com[pelvis, 1])

    # ---- Frames (hzd.frames), the command (episode.command_at), termination (Eq. 15).
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(_clip(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    cos_pitch = max(math.cos(pitch), 0.05)
    s = wy * math.sin(roll) + wz * math.cos(roll)
    roll_rate = wx + s * math.sin(pitch) / cos_pitch
    pitch_rate = wy * math.cos(roll) - wz * math.sin(roll)
    yaw_rate = s / cos_pitch
    cy_, sy_ = math.cos(yaw), math.sin(yaw)
    vx, vy = cy_ * lvx + sy_ * lvy, -sy_ * lvx + cy_ * lvy
    cx, cy = _command(cmd_t, cmd, t)
    max_angle = fc[C_MAX_ANGLE]
    fdx, fdy, fdz = f0x - f1x, f0y - f1y, f0z - f1z
    terminated = (abs(roll) >= max_angle or abs(pitch) >= max_angle or abs(yaw) >= max_angle
                  or pz <= fc[C_HEIGHT_LOW] or pz >= fc[C_HEIGHT_HIGH]
                  or math.sqrt(fdx * fdx + fdy * fdy + fdz * fdz) < fc[C_MIN_FOOT_DISTANCE])
    alive = not terminated

    # ---- 1. Swap legs when the step is over (hzd.controller.tick).
    stance = ist[I_STANCE]
    # The step clock in float32, as the JAX tick computes it (same swap and mid-step ticks).
    elapsed = np.float32(t) - np.float32(row[F_STEP_START_T])
    swing = 1 - stance
    touchdown = elapsed > np.float32(0.5 * t_step) and (f0z if swing == 0 else f1z) < fc[C_TOUCHDOWN_HEIGHT]
    if elapsed >= np.float32(t_step - 0.5 * dt) or (ic[K_TOUCHDOWN_SWAP] != 0 and touchdown):
        n = max(row[F_NSAMPLES], 1.0)
        has_samples = row[F_NSAMPLES] > 0
        if ic[K_NOMINAL] != 0:  # _next_mirror_posture: the end posture, hip rolls leaked
            captured = ist[I_MID_CAPTURED] != 0
            for j in range(_L):  # T q: swap the legs, flip hip roll and yaw
                left, right = row[F_MIRROR_Q + j], row[F_MIRROR_Q + _L + j]
                row[F_MIRROR_Q + j], row[F_MIRROR_Q + _L + j] = _FLIP[j] * right, _FLIP[j] * left
            if captured:
                row[F_MIRROR_Q + swing * _L + symmetry.HIP_PITCH] += row[F_FOOT_OFFSET]
                row[F_MIRROR_Q + swing * _L + symmetry.HIP_ROLL] += row[F_FOOT_OFFSET + 1]
            if ic[K_LEAK] != 0:
                roll_left = row[F_MIRROR_Q + symmetry.HIP_ROLL]
                roll_right = row[F_MIRROR_Q + _L + symmetry.HIP_ROLL]
                width = (1.0 - fc[C_WIDTH_LEAK]) * (0.5 * (roll_left - roll_right))
                lean = (1.0 - fc[C_LEAN_LEAK]) * (0.5 * (roll_left + roll_right))
                row[F_MIRROR_Q + symmetry.HIP_ROLL] = lean + width
                row[F_MIRROR_Q + _L + symmetry.HIP_ROLL] = lean - width
        else:
            for k in range(10):
                row[F_MIRROR_Q + k] = q[k]
        for k in range(10):
            row[F_START_Q + k] = q[k]
        for k in range(2):
            row[F_AVG_V_PREV + k] = row[F_AVG_V + k]
            if has_samples:
                row[F_AVG_V + k] = row[F_VSUM + k] / n
                row[F_AVG_E + k] = row[F_ESUM + k] / n
            row[F_VSUM + k] = 0.0
            row[F_ESUM + k] = 0.0
        row[F_NSAMPLES] = 0.0
        row[F_STEP_START_T] = t
        stance = 1 - stance
        ist[I_STANCE] = stance
        ist[I_STEP_COUNT] += 1
        ist[I_MID_CAPTURED] = 0
    swing = 1 - stance
    tau = float(min(max((np.float32(t) - np.float32(row[F_STEP_START_T])) / np.float32(t_step), np.float32(0.0)),
                    np.float32(1.0)))
    row[F_VSUM] += vx
    row[F_VSUM + 1] += vy
    row[F_ESUM] += vx - cx
    row[F_ESUM + 1] += vy - cy
    row[F_NSAMPLES] += 1.0

    # ---- 2. The policy, every tick.
    raw[0], raw[1], raw[2], raw[3] = cx, cy, row[F_AVG_V], row[F_AVG_V + 1]
    raw[4], raw[5], raw[6], raw[7], raw[8] = row[F_AVG_E], row[F_AVG_E + 1], roll, pitch, yaw
    raw[9], raw[10], raw[11] = roll_rate, pitch_rate, yaw_rate
    mirror_obs = ic[K_MIRROR_OBS] != 0 and stance == 0
    for k in range(12):
        value = raw[k] * _OBS_SIGNS[k] if mirror_obs else raw[k]
        raw[k] = _clip((value - input_low[k]) / input_range[k] - 0.5, -0.5, 0.5)
    _mlp(theta, raw, outputs, layer_sizes, bias_offset, kernel_offset)
    for k in range(outputs.shape[0]):
        outputs[k] = output_low[k] + outputs[k] * output_range[k]  # decode: alpha_free, kd, kfp, kt
    kd0 = NUM_ALPHA_OUTPUTS
    kfp0 = kd0 + NUM_KD
    kt0 = kfp0 + NUM_KFP

    # ---- 3. Mid-step velocity v[k] and the foot-placement offsets, Eqs. (4, 5).
    if tau >= 0.5 and ist[I_MID_CAPTURED] == 0:
        vmx, vmy = row[F_VSUM] / row[F_NSAMPLES], row[F_VSUM + 1] / row[F_NSAMPLES]
        first = ist[I_STEP_COUNT] == 0
        vpx = vmx if first else row[F_MID_V]
        vpy = vmy if first else row[F_MID_V + 1]
        change_y = row[F_AVG_V + 1] - row[F_AVG_V_PREV + 1] if ic[K_STEP_MEANS] != 0 else vmy - vpy
        row[F_FOOT_OFFSET] = outputs[kfp0] * (vmx - cx) + outputs[kfp0 + 1] * (vmx - vpx)
        row[F_FOOT_OFFSET + 1] = outputs[kfp0 + 2] * (vmy - cy) + outputs[kfp0 + 3] * change_y
        row[F_MID_V], row[F_MID_V + 1] = vmx, vmy
        row[F_MID_V_PREV], row[F_MID_V_PREV + 1] = vpx, vpy
        ist[I_MID_CAPTURED] = 1

    # ---- 4. Bezier targets, Eq. (2), in role coordinates; alpha[5] by impact invariance.
    _to_role(row[F_START_Q:F_START_Q + 10], stance, role)
    _to_role(row[F_MIRROR_Q:F_MIRROR_Q + 10], stance, role2)
    for r in range(8):
        alpha[6 * r] = role[r]
        for k in range(NUM_FREE_COEFFS):
            alpha[6 * r + 1 + k] = outputs[r * NUM_FREE_COEFFS + k]
    for j in range(4):  # swap_roles: [st, sw] -> [F sw, F st]
        alpha[6 * j + 5] = _FLIP[j] * role2[4 + j]
        alpha[6 * (4 + j) + 5] = _FLIP[j] * role2[j]
    powers, rest = w[169:175], w[175:181]  # tau**k and (1 - tau)**k, k = 0..5 (0**0 = 1)
    powers[0], rest[0] = 1.0, 1.0
    for k in range(1, 6):
        powers[k], rest[k] = powers[k - 1] * tau, rest[k - 1] * (1.0 - tau)
    for r in range(8):
        value, rate = 0.0, 0.0
        for k in range(6):
            value += alpha[6 * r + k] * (_BINOM5[k] * powers[k] * rest[5 - k])
        for k in range(5):
            rate += (5.0 * (alpha[6 * r + k + 1] - alpha[6 * r + k])) * (_BINOM4[k] * powers[k] * rest[4 - k])
        role[r], role2[r] = value, rate / t_step
    # Eq. (8): swing ankle level; the stance ankle passive.
    chain_q, chain_dq = 0.0, 0.0
    for k in range(4):
        chain_q += jq[swing * _NUM_LEG_JOINTS + _CHAIN[k]]
        chain_dq += jdq[swing * _NUM_LEG_JOINTS + _CHAIN[k]]
    foot_q = pitch - chain_q + fc[C_ANKLE_OFFSET]
    foot_dq = pitch_rate - chain_dq
    stance_foot, swing_foot = stance * _L + symmetry.FOOT, swing * _L + symmetry.FOOT
    # role_to_joints: the 8 roles onto the legs, into jq and jdq, which are no longer needed.
    q_des, dq_des = jq[0:10], jdq[0:10]
    for j in range(4):
        if stance == 1:
            q_des[j], q_des[_L + j] = role[4 + j], role[j]
            dq_des[j], dq_des[_L + j] = role2[4 + j], role2[j]
        else:
            q_des[j], q_des[_L + j] = _FLIP[j] * role[j], _FLIP[j] * role[4 + j]
            dq_des[j], dq_des[_L + j] = _FLIP[j] * role2[j], _FLIP[j] * role2[4 + j]
    q_des[swing_foot], q_des[stance_foot] = foot_q, q[stance_foot]
    dq_des[swing_foot], dq_des[stance_foot] = foot_dq, 0.0
    # Eqs. (4, 5): the foot-placement offsets, ramped in after mid-step.
    ramp = fc[C_RAMP]
    sr = _clip((tau - 0.5) / ramp, 0.0, 1.0)
    weight, dweight = sr * sr * (3.0 - 2.0 * sr), 6.0 * sr * (1.0 - sr) / ramp
    pitch_joint, roll_joint = swing * _L + symmetry.HIP_PITCH, swing * _L + symmetry.HIP_ROLL
    q_des[pitch_joint] += weight * row[F_FOOT_OFFSET]
    q_des[roll_joint] += weight * row[F_FOOT_OFFSET + 1]
    dq_des[pitch_joint] += dweight / t_step * row[F_FOOT_OFFSET]
    dq_des[roll_joint] += dweight / t_step * row[F_FOOT_OFFSET + 1]
    # Eqs. (6, 7): torso regulation on the stance hip roll and pitch.
    u_roll = outputs[kt0] * roll + outputs[kt0 + 1] * roll_rate
    u_pitch = outputs[kt0 + 2] * pitch + outputs[kt0 + 3] * pitch_rate

    # ---- PD torque (the reward's effort term), servo controls, reward.
    torque_sq = 0.0
    for k in range(10):
        kp = 0.0 if k == stance_foot else kp_base[k]
        kd = 0.0 if k == stance_foot else outputs[kd0 + (k % _L)]
        ff = 0.0
        if k == stance * _L + symmetry.HIP_ROLL:
            ff = u_roll
        elif k == stance * _L + symmetry.HIP_PITCH:
            ff = -u_pitch
        torque = _clip(kp * (q_des[k] - q[k]) + kd * (dq_des[k] - dq[k]) + ff, -torque_limit[k], torque_limit[k])
        torque_sq += torque * torque
        if alive:
            ctrl[servo_ids[0, k]] = kp * q_des[k] + kd * dq_des[k] + ff
            ctrl[servo_ids[1, k]] = -kp
            ctrl[servo_ids[2, k]] = -kd
        else:
            ctrl[servo_ids[0, k]] = 0.0
            ctrl[servo_ids[1, k]] = 0.0
            ctrl[servo_ids[2, k]] = 0.0
    for j in range(3):
        force = 0.0
        if alive:
            for k in range(push_t.shape[0]):  # the push's end in float32, as the JAX tick's
                end = np.float64(np.float32(push_t[k]) + np.float32(push_dur[k]))
                if t >= push_t[k] and t < end:
                    force += push_f[k, j]
        xfrc[pelvis, j] = force
    if alive:
        midx, midy = 0.5 * (f0x + f1x), 0.5 * (f0y + f1y)
        lateral = -sy_ * fdx + cy_ * fdy
        terms[0] = math.exp(-fc[C_VX_SCALE] * (vx - cx) ** 2)
        terms[1] = math.exp(-fc[C_VY_SCALE] * (vy - cy) ** 2)
        terms[2] = math.exp(-fc[C_HEIGHT_SCALE] * (pz - fc[C_HEIGHT_TARGET]) ** 2)
        terms[3] = math.exp(-fc[C_TORQUE_SCALE] * (torque_sq / 10.0))
        terms[4] = math.exp(-fc[C_COM_SCALE] * ((comx - midx) ** 2 + (comy - midy) ** 2))
        terms[5] = math.exp(-fc[C_ORIENTATION_SCALE] * (roll * roll + pitch * pitch + yaw * yaw))
        terms[6] = math.exp(-fc[C_ANGVEL_SCALE] * (wx * wx + wy * wy + wz * wz))
        terms[7] = math.exp(-fc[C_FOOT_DISTANCE_SCALE] * (lateral - fc[C_FOOT_DISTANCE_TARGET]) ** 2)
        terms[8] = math.exp(-fc[C_STEP_VELOCITY_SCALE] * row[F_AVG_E] ** 2)
        terms[9] = math.exp(-fc[C_STEP_VELOCITY_SCALE] * row[F_AVG_E + 1] ** 2)
        reward = fc[C_ALIVE_BONUS]
        for k in range(10):
            reward += weights[k] * terms[k]
            row[F_TERMS + k] += terms[k]
        row[F_TOTAL] += reward
        ist[I_NUM_TICKS] += 1
    ist[I_ALIVE] = 1 if alive else 0
    return alive


@numba.njit(cache=True, inline="always")
def tick_time(tick, dt):
    """The JAX tick's float32 clock at a tick, s (callable from Python too)."""
    return np.float64(np.float32(tick) * np.float32(dt))


@numba.njit(cache=True, inline="always")
def command_segment(cmd_t, t):
    """`episode.command_at`'s row: the index of the command segment in force at t (callable from Python too)."""
    segment = -1
    for k in range(cmd_t.shape[0]):
        if cmd_t[k] <= t:
            segment += 1
    return min(max(segment, 0), cmd_t.shape[0] - 1)


@numba.njit(cache=True, inline="always")
def _command(cmd_t, cmd, t):
    """`episode.command_at`: the command in force at t -> (vx, vy)."""
    segment = command_segment(cmd_t, t)
    return cmd[segment, 0], cmd[segment, 1]


@numba.njit(cache=True)
def _record(k, tick, qpos, qvel, row, ist, cmd_t, cmd, pelvis_force, dt, state_out, ticks_out):
    """One `Recording` row: the state the tick read, and its outcome (alive, stance, step start, force, command)."""
    nq = qpos.shape[0]
    for i in range(nq):
        state_out[i] = qpos[i]
    for i in range(qvel.shape[0]):
        state_out[nq + i] = qvel[i]
    ticks_out[R_ALIVE] = ist[I_ALIVE]
    ticks_out[R_STANCE] = ist[I_STANCE]
    ticks_out[R_STEP_START_T] = row[F_STEP_START_T]
    for j in range(3):
        ticks_out[R_FORCE + j] = pelvis_force[j]
    cx, cy = _command(cmd_t, cmd, tick_time(tick, dt))
    ticks_out[R_COMMAND], ticks_out[R_COMMAND + 1] = cx, cy


@numba.njit(cache=True, parallel=True)
def _tick(tick, expected_time, thetas, fs, ist, cmd_t, cmd, push_t, push_dur, push_f, qpos, qvel, sim_time,
          site_xpos, subtree_com, ctrl, xfrc, alive_out, scratch, fc, ic, joint_qpos, joint_qvel, foot_sites,
          servo_ids, torque_limit, kp_base, input_low, input_range, output_low, output_range, weights, layer_sizes,
          bias_offset, kernel_offset):
    """`_tick_one` for every simulation of a batch's arrays ((N, nq), ...); returns how many are alive."""
    num_alive = 0
    for b in numba.prange(thetas.shape[0]):
        alive = _tick_one(tick, expected_time, thetas[b], fs[b], ist[b], cmd_t[b], cmd[b], push_t[b], push_dur[b],
                          push_f[b], qpos[b], qvel[b], sim_time[b], site_xpos[b], subtree_com[b], ctrl[b], xfrc[b],
                          scratch[b], fc, ic, joint_qpos, joint_qvel, foot_sites, servo_ids, torque_limit, kp_base,
                          input_low, input_range, output_low, output_range, weights, layer_sizes, bias_offset,
                          kernel_offset)
        alive_out[b] = alive
        if alive:
            num_alive += 1
    return num_alive


# The parallel loops below only hand each simulation to a compiled helper. numba's parallel transforms do not
# see what the MuJoCo calls do to an MjData (reached through addresses): inside a prange body they moved an
# array write to the state past mj_resetData (seen, and caught by the tests). A call to a helper stays in place.

@numba.njit(cache=True, parallel=True, nogil=True)
def _rollout(num_workers, first_tick, num_ticks, substeps, physics_dt, start_time, functions, model, pointers, sizes,
             thetas, fs, ist, cmd_t, cmd, push_t, push_dur, push_f, rec_state, rec_ticks, rec_length, scratch, fc, ic,
             joint_qpos, joint_qvel, foot_sites, servo_ids, torque_limit, kp_base, input_low, input_range, output_low,
             output_range, weights, layer_sizes, bias_offset, kernel_offset):
    """Whole episodes (`_episode`) on num_workers threads, one loop iteration each, that take the simulations
    one at a time (`_worker`), so that a thread whose robots fell early runs more of the others."""
    counter = np.zeros(1, np.int64)
    for _ in numba.prange(num_workers):
        _worker(counter, first_tick, num_ticks, substeps, physics_dt, start_time, functions, model, pointers, sizes,
                thetas, fs, ist, cmd_t, cmd, push_t, push_dur, push_f, rec_state, rec_ticks, rec_length, scratch, fc,
                ic, joint_qpos, joint_qvel, foot_sites, servo_ids, torque_limit, kp_base, input_low, input_range,
                output_low, output_range, weights, layer_sizes, bias_offset, kernel_offset)


@numba.njit(cache=True)
def _worker(counter, first_tick, num_ticks, substeps, physics_dt, start_time, functions, model, pointers, sizes,
            thetas, fs, ist, cmd_t, cmd, push_t, push_dur, push_f, rec_state, rec_ticks, rec_length, scratch, fc, ic,
            joint_qpos, joint_qvel, foot_sites, servo_ids, torque_limit, kp_base, input_low, input_range, output_low,
            output_range, weights, layer_sizes, bias_offset, kernel_offset):
    """One thread of `_rollout`: the episode of the next simulation nobody has taken, until none is left."""
    b = _take(counter)
    while b < thetas.shape[0]:
        _episode(first_tick, num_ticks[b], substeps, physics_dt, start_time, functions, model, pointers[b], sizes,
                 thetas[b], fs[b], ist[b], cmd_t[b], cmd[b], push_t[b], push_dur[b], push_f[b], rec_state[b],
                 rec_ticks[b], rec_length[b:b + 1], scratch[b],
                 fc, ic, joint_qpos, joint_qvel, foot_sites, servo_ids, torque_limit, kp_base,
                 input_low, input_range, output_low, output_range, weights, layer_sizes, bias_offset, kernel_offset)
        b = _take(counter)


@numba.njit(cache=True)
def _episode(first_tick, num_ticks, substeps, physics_dt, start_time, functions, model, p, sizes, theta, row, ist,
             cmd_t, cmd, push_t, push_dur, push_f, rec_state, rec_ticks, rec_length, w, fc, ic, joint_qpos,
             joint_qvel, foot_sites, servo_ids, torque_limit, kp_base, input_low, input_range, output_low,
             output_range, weights, layer_sizes, bias_offset, kernel_offset):
    """One simulation, tick after tick: `_tick_one` on its MjData's arrays (addresses p), a recorded row while
    the recording has room, then `substeps` physics steps (mj_step2, mj_step1), until its robot is no longer
    alive or num_ticks have run. The clock the finite check compares with accumulates as `NativeBackend`'s."""
    nq, nv, nu, nsite, nbody = sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
    step1, step2, get_state = functions[_MJ_STEP1], functions[_MJ_STEP2], functions[_MJ_GET_STATE]
    data = p[P_DATA]
    qpos = numba.carray(_as_pointer(p[P_QPOS]), (nq,), np.float64)
    qvel = numba.carray(_as_pointer(p[P_QVEL]), (nv,), np.float64)
    ctrl = numba.carray(_as_pointer(p[P_CTRL]), (nu,), np.float64)
    xfrc = numba.carray(_as_pointer(p[P_XFRC]), (nbody, 6), np.float64)
    site_xpos = numba.carray(_as_pointer(p[P_SITE_XPOS]), (nsite, 3), np.float64)
    subtree_com = numba.carray(_as_pointer(p[P_SUBTREE_COM]), (nbody, 3), np.float64)
    clock = np.zeros(1)  # mj_getState writes the simulation's time here
    expected_time = start_time
    for k in range(num_ticks):
        _call_get_time(get_state, model, data, clock.ctypes.data)
        alive = _tick_one(first_tick + k, expected_time, theta, row, ist, cmd_t, cmd, push_t, push_dur, push_f, qpos,
                          qvel, clock[0], site_xpos, subtree_com, ctrl, xfrc, w, fc, ic, joint_qpos, joint_qvel,
                          foot_sites, servo_ids, torque_limit, kp_base, input_low, input_range, output_low,
                          output_range, weights, layer_sizes, bias_offset, kernel_offset)
        if k < rec_state.shape[0]:
            _record(k, first_tick + k, qpos, qvel, row, ist, cmd_t, cmd, xfrc[ic[K_PELVIS_BODY]], fc[C_DT],
                    rec_state[k], rec_ticks[k])
            rec_length[0] = k + 1
        if not alive:
            break
        _steps(substeps, step1, step2, model, data)
        expected_time += substeps * physics_dt


@numba.njit(cache=True)
def _steps(num_steps, step1, step2, model, data):
    for _ in range(num_steps):
        _call(step2, model, data)
        _call(step1, model, data)


@numba.njit(cache=True, parallel=True, nogil=True)
def _physics(num_workers, num_steps, functions, model, pointers):
    """`_rollout` without the controller: num_steps physics steps (mj_step2, mj_step1) of every simulation,
    handed out in the same way."""
    counter = np.zeros(1, np.int64)
    for _ in numba.prange(num_workers):
        _physics_worker(counter, num_steps, functions, model, pointers)


@numba.njit(cache=True)
def _physics_worker(counter, num_steps, functions, model, pointers):
    b = _take(counter)
    while b < pointers.shape[0]:
        _steps(num_steps, functions[_MJ_STEP1], functions[_MJ_STEP2], model, pointers[b, P_DATA])
        b = _take(counter)


@numba.njit(cache=True, parallel=True, nogil=True)
def _reset(qpos, qvel, functions, model, pointers):
    """`Simulations.reset`: mj_resetData, the state, mj_forward, for every simulation."""
    for b in numba.prange(pointers.shape[0]):
        _reset_one(qpos[b], qvel[b], functions, model, pointers[b])


@numba.njit(cache=True)
def _reset_one(qpos, qvel, functions, model, p):
    _call(functions[_MJ_RESET_DATA], model, p[P_DATA])
    sim_qpos = numba.carray(_as_pointer(p[P_QPOS]), qpos.shape, np.float64)
    sim_qvel = numba.carray(_as_pointer(p[P_QVEL]), qvel.shape, np.float64)
    for i in range(qpos.shape[0]):
        sim_qpos[i] = qpos[i]
    for i in range(qvel.shape[0]):
        sim_qvel[i] = qvel[i]
    _call(functions[_MJ_FORWARD], model, p[P_DATA])
