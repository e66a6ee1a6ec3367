"""`task/core.py` compiled: one control tick of the walking task for one robot, composed from the kernel's
modules as `task.core.Task.tick` composes the JAX ones: the backend's finite check, the robot state,
Eq. (15) termination, the policy inputs' noise, the controller, the PD torque the reward scores, the servo
controls, the push, the reward terms and totals.

`KernelSpec` holds everything constant (`make_spec`): its scalars (`KernelConfig`) and arrays
(`KernelTables`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from hzd_mjx.config import Config
from hzd_mjx.hzd.params import output_bounds
from hzd_mjx.hzd.policy import Policy, input_ranges
from hzd_mjx.kernel import controller, episode, noise, observation, pd, policy, reward, termination
from hzd_mjx.kernel.state import F, F_COLUMNS, I, W
from hzd_mjx.task import core
from hzd_mjx.task import reward as reward_lib

_XYZ = 3


class KernelConfig(NamedTuple):
    """The kernel's scalars, named after the configuration's keys (a struct of scalars: free to pass)."""

    # env (EnvConfig).
    control_dt_s: float
    physics_dt_s: float
    max_abs_angle_rad: float
    pelvis_height_low_m: float
    pelvis_height_high_m: float
    min_foot_distance_m: float
    pelvis_body: int  # the model's pelvis body id
    # controller (ControllerConfig).
    step_time_s: float
    touchdown_height_m: float
    touchdown_swap: bool
    nominal_end: bool  # step_end_posture == "nominal"
    width_leak: float
    lean_leak: float
    leak: bool  # width_leak or lean_leak
    step_means_derivative: bool  # lateral_derivative == "step_means"
    foot_placement_ramp: float
    ankle_offset_rad: float
    # policy (PolicyConfig).
    mirror_observation: bool
    # reward (RewardConfig).
    vx_scale: float
    vy_scale: float
    height_scale: float
    height_target_m: float
    torque_scale: float
    com_scale: float
    orientation_scale: float
    angvel_scale: float
    foot_distance_target_m: float
    foot_distance_scale: float
    step_velocity_scale: float
    alive_bonus: float


class KernelTables(NamedTuple):
    """The kernel's arrays: the model's indices, the controller's gains and bounds, the network's layout."""

    joint_qpos: np.ndarray  # (14,) int64, names.Layout
    joint_qvel: np.ndarray  # (14,) int64
    foot_sites: np.ndarray  # (2,) int64, left and right
    servo_ids: np.ndarray  # (3, 10) int64, the u0, kp and kd servos
    torque_limit: np.ndarray  # (10,) N m
    kp: np.ndarray  # (10,) ControllerConfig.kp on both legs
    output_low: np.ndarray  # (45,) `hzd.params.output_bounds`
    output_span: np.ndarray  # (45,) high - low
    input_low: np.ndarray  # (12,) `hzd.policy.input_ranges`
    input_span: np.ndarray  # (12,) high - low
    layer_sizes: np.ndarray  # (num_layers + 1,) int64
    bias_offset: np.ndarray  # (num_layers,) int64, into theta
    kernel_offset: np.ndarray  # (num_layers,) int64, (n_in, n_out) row-major
    weights: np.ndarray  # (10,) the reward weights, core.TASK_TERMS order


class KernelSpec(NamedTuple):
    """Everything constant the kernel reads (`make_spec`), one struct the loops pass down whole. The numba
    functions of the kernel's modules take its scalars (`config`, free to pass into inlined code) and the
    arrays they read, not the struct (docs/native_kernel.md)."""

    config: KernelConfig
    tables: KernelTables


def _indices(x) -> np.ndarray:
    return np.ascontiguousarray(x, np.int64)


def make_config(cfg: Config, pelvis_body: int) -> KernelConfig:
    """The kernel's scalars of a configuration, on a model whose pelvis body has id pelvis_body."""
    env, ctl, rew = cfg.env, cfg.controller, cfg.reward
    return KernelConfig(
        control_dt_s=float(env.control_dt_s), physics_dt_s=float(env.physics_dt_s),
        max_abs_angle_rad=float(env.max_abs_angle_rad), pelvis_height_low_m=float(env.pelvis_height_range_m[0]),
        pelvis_height_high_m=float(env.pelvis_height_range_m[1]), min_foot_distance_m=float(env.min_foot_distance_m),
        pelvis_body=int(pelvis_body),
        step_time_s=float(ctl.step_time_s), touchdown_height_m=float(ctl.touchdown_height_m),
        touchdown_swap=bool(ctl.touchdown_swap), nominal_end=ctl.step_end_posture == "nominal",
        width_leak=float(ctl.width_leak), lean_leak=float(ctl.lean_leak), leak=bool(ctl.width_leak or ctl.lean_leak),
        step_means_derivative=ctl.lateral_derivative == "step_means", foot_placement_ramp=float(ctl.foot_placement_ramp),
        ankle_offset_rad=float(ctl.ankle_offset_rad), mirror_observation=bool(cfg.policy.mirror_observation),
        **{name: float(getattr(rew, name)) for name in (
            "vx_scale", "vy_scale", "height_scale", "height_target_m", "torque_scale", "com_scale", "orientation_scale",
            "angvel_scale", "foot_distance_target_m", "foot_distance_scale", "step_velocity_scale", "alive_bonus")},
    )


def _spec(cfg: Config, policy_net: Policy, pelvis_body: int, **model_tables: np.ndarray) -> KernelSpec:
    """The spec of a configuration and its network; model_tables: KernelTables' model index fields."""
    hidden = tuple(cfg.policy.hidden_sizes)
    if max(hidden, default=0) > policy.MAX_WIDTH:  # Config.check says so first, naming the key
        raise ValueError(f"native numba tick: policy.hidden_sizes {hidden} exceed {policy.MAX_WIDTH} units per layer")
    bias_offset, kernel_offset = policy.layer_offsets(policy_net)
    in_low, in_high = input_ranges(cfg.policy)
    out_low, out_high = output_bounds(cfg.controller)
    tables = KernelTables(
        **model_tables, kp=np.tile(np.asarray(cfg.controller.kp, np.float64), 2), output_low=out_low,
        output_span=out_high - out_low, input_low=in_low, input_span=in_high - in_low,
        layer_sizes=np.array([policy_net.num_inputs, *hidden, policy_net.num_outputs], np.int64),
        bias_offset=bias_offset, kernel_offset=kernel_offset,
        weights=np.asarray(reward_lib.weight_vector(cfg.reward, core.TASK_TERMS), np.float64),
    )
    return KernelSpec(make_config(cfg, pelvis_body), tables)


def make_spec(task: core.Task, servo_ids: np.ndarray) -> KernelSpec:
    """The kernel's constants for `task` on a model with these servo actuator ids (3, 10)."""
    layout = task.layout
    return _spec(task.config, task.policy, layout.pelvis_body, joint_qpos=_indices(layout.joint_qpos),
                 joint_qvel=_indices(layout.joint_qvel), foot_sites=_indices(layout.foot_sites),
                 servo_ids=_indices(servo_ids), torque_limit=np.asarray(layout.motor_torque_limit, np.float64))


def controller_spec(cfg: Config, policy_net: Policy) -> KernelSpec:
    """The constants `controller.tick` reads, for a robot without a MuJoCo model (`hzd_mjx.export`): the
    model's index tables are empty, which only the functions that read MuJoCo's arrays would notice."""
    none = np.zeros(0, np.int64)
    return _spec(cfg, policy_net, 0, joint_qpos=none, joint_qvel=none, foot_sites=none,
                 servo_ids=np.zeros((3, 0), np.int64), torque_limit=np.zeros(0))


class Sim(NamedTuple):
    """One simulation's MuJoCo arrays (float64): read qpos (nq,), qvel (nv,), site_xpos (nsite, 3),
    subtree_com (nbody, 3); written ctrl (nu,), xfrc (nbody, 6)."""

    qpos: np.ndarray
    qvel: np.ndarray
    site_xpos: np.ndarray
    subtree_com: np.ndarray
    ctrl: np.ndarray
    xfrc: np.ndarray


@numba.njit(cache=True, inline="always")
def tick_time(tick, dt):
    """The JAX tick's float32 clock at a tick, s (callable from Python too)."""
    return np.float64(np.float32(tick) * np.float32(dt))


@numba.njit(cache=True, inline="always")
def finite(cfg, qpos, qvel, sim_time, expected_time):
    """The backend's finite check: the state is finite and the clock where it should be (not reset)."""
    ok = abs(sim_time - expected_time) < 0.5 * cfg.physics_dt_s
    for i in range(qpos.shape[0]):
        ok = ok and math.isfinite(qpos[i])
    for i in range(qvel.shape[0]):
        ok = ok and math.isfinite(qvel[i])
    return ok


@numba.njit(cache=True, inline="always")
def servo_controls(servo_ids, w, alive, ctrl):
    """`task.core.servo_controls` of the targets in w, into the servos' (servo_ids (3, 10)) ctrl; zero if not
    alive."""
    kp, kd, q_des, dq_des, tau_ff = w[W.kp], w[W.kd], w[W.q_des], w[W.dq_des], w[W.tau_ff]
    for k in range(kp.shape[0]):
        if alive:
            ctrl[servo_ids[0, k]] = kp[k] * q_des[k] + kd[k] * dq_des[k] + tau_ff[k]
            ctrl[servo_ids[1, k]] = -kp[k]
            ctrl[servo_ids[2, k]] = -kd[k]
        else:
            ctrl[servo_ids[0, k]] = 0.0
            ctrl[servo_ids[1, k]] = 0.0
            ctrl[servo_ids[2, k]] = 0.0


@numba.njit(cache=True, inline="always")
def _stop(servo_ids, pelvis, ist, ctrl, xfrc):
    """A robot that fell or diverged: not alive, zero controls and push."""
    ist[I.alive] = 0
    for r in range(servo_ids.shape[0]):
        for k in range(servo_ids.shape[1]):
            ctrl[servo_ids[r, k]] = 0.0
    for j in range(_XYZ):
        xfrc[pelvis, j] = 0.0


@numba.njit(cache=True)
def tick_one(tick, expected_time, sim_time, spec, theta, row, ist, schedules, sim, w):
    """One robot's control tick (`task.core.Task.tick`): rows of its state (row (FLOAT.size,), ist (INT.size,)),
    its `episode.Schedules`, its MuJoCo arrays (`Sim`, the simulation's time sim_time, s, and the clock the
    finite check expects), its scratch row w (`state.SCRATCH.size`). Updates row and ist, writes ctrl and
    the pelvis push into xfrc; returns whether the robot is alive. A robot that ended or diverged is not
    computed (the JAX tick computes it on zeros and discards it)."""
    cfg, tables = spec.config, spec.tables
    servo_ids, torque_limit, weights = tables.servo_ids, tables.torque_limit, tables.weights
    qpos, qvel, ctrl, xfrc = sim.qpos, sim.qvel, sim.ctrl, sim.xfrc
    is_finite = finite(cfg, qpos, qvel, sim_time, expected_time)
    diverged = ist[I.diverged] != 0 or not is_finite
    ist[I.diverged] = 1 if diverged else 0
    if ist[I.alive] == 0 or diverged:
        _stop(servo_ids, cfg.pelvis_body, ist, ctrl, xfrc)
        return False
    t = tick_time(tick, cfg.control_dt_s)
    robot = observation.robot_state(cfg, tables, t, qpos, qvel, sim.site_xpos, sim.subtree_com, w)
    rpy, velocity, command, torque = w[W.rpy], w[W.velocity], w[W.command], w[W.torque]
    controller.orientation(robot, w)
    command[0], command[1] = episode.command_at(schedules, t)
    alive = not termination.terminated(cfg, rpy, robot.pelvis_pos, robot.foot_pos)
    input_noise = w[W.noise]
    if schedules.obs_noise_scale != 0.0:
        noise.input_noise(schedules.noise_seed, tick, schedules.obs_noise_scale, input_noise)
    else:
        input_noise[:] = 0.0
    controller.tick(cfg, tables, theta, row, ist, robot, t, w)
    pd.pd_torque(w[W.q_des], w[W.dq_des], w[W.kp], w[W.kd], w[W.tau_ff], w[W.q], w[W.dq], torque_limit, torque)
    servo_controls(servo_ids, w, alive, ctrl)
    force = w[W.force]
    episode.push_force_at(schedules, t, force)
    push = xfrc[cfg.pelvis_body]
    for j in range(_XYZ):
        push[j] = force[j] if alive else 0.0
    terms = w[W.terms]  # computed for every robot that was alive, counted for those still alive
    reward.reward_terms(cfg, robot, rpy, velocity, command, torque, row[F_COLUMNS.avg_error], terms)
    value = reward.total(cfg, weights, terms)
    if alive:
        for k in range(terms.shape[0]):
            row[F.terms + k] += terms[k]
        row[F.total] += value
        ist[I.num_ticks] += 1
    ist[I.alive] = 1 if alive else 0
    return alive
