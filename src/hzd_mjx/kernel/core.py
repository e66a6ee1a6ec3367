"""`task/core.py` compiled: one control tick of the walking task for one robot, composed from the kernel's
modules as `task.core.Task.tick` composes the JAX ones: the backend's finite check, the robot state,
Eq. (15) termination, the policy inputs' noise, the controller, the PD torque the reward scores, the servo
controls, the push, the reward terms and totals.

`KernelSpec` holds everything constant (`make_spec`): its scalars (`KernelConfig`, derived from the
configuration's dataclasses: a new scalar option reaches the kernel as `cfg.<its name>`) and arrays
(`KernelTables`).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import typing
from typing import Any, Callable, NamedTuple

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


# The configuration's sections whose scalars (bool, int and float fields) the kernel reads, under their names.
_SECTIONS = ("env", "controller", "policy", "reward")
_SCALAR_TYPES = (bool, int, float)
# The kernel's scalars that are not a configuration scalar of their name: (name, type, value of a Config).
_DERIVED: tuple[tuple[str, type, Callable[[Config], Any]], ...] = (
    ("pelvis_height_low_m", float, lambda c: c.env.pelvis_height_range_m[0]),
    ("pelvis_height_high_m", float, lambda c: c.env.pelvis_height_range_m[1]),
    ("nominal_end", bool, lambda c: c.controller.step_end_posture == "nominal"),
    ("step_means_derivative", bool, lambda c: c.controller.lateral_derivative == "step_means"),
    ("leak", bool, lambda c: bool(c.controller.width_leak or c.controller.lean_leak)),
)
_MODEL_SCALARS = (("pelvis_body", int),)  # the model's pelvis body id


def _config_scalars() -> tuple[tuple[str, str, type], ...]:
    """(section, name, type) of every scalar field of the `_SECTIONS` dataclasses, in field order."""
    section_types = typing.get_type_hints(Config)
    found = []
    for section in _SECTIONS:
        hints = typing.get_type_hints(section_types[section])
        found += [(section, f.name, hints[f.name]) for f in dataclasses.fields(section_types[section])
                  if hints[f.name] in _SCALAR_TYPES]
    return tuple(found)


_CONFIG_SCALARS = _config_scalars()


def _kernel_config_type() -> type:
    names = [name for _, name, _ in _CONFIG_SCALARS] + [name for name, _, _ in _DERIVED] + [n for n, _ in _MODEL_SCALARS]
    if len(set(names)) != len(names):
        raise TypeError(f"kernel config: a scalar name is used twice: {sorted(n for n in names if names.count(n) > 1)}")
    kernel_config = collections.namedtuple("KernelConfig", names, module=__name__)
    kernel_config.__doc__ = ("The kernel's scalars (a struct of scalars: free to pass): every bool, int and float "
                             "field of the configuration's env, controller, policy and reward sections under its "
                             "name, the `_DERIVED` values, and the model's pelvis body id.")
    return kernel_config


KernelConfig = _kernel_config_type()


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
    values = {name: kind(getattr(getattr(cfg, section), name)) for section, name, kind in _CONFIG_SCALARS}
    values.update({name: kind(value(cfg)) for name, kind, value in _DERIVED})
    return KernelConfig(**values, pelvis_body=int(pelvis_body))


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
    command[0], command[1], command[2] = episode.command_at(schedules, t)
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
    reward.reward_terms(cfg, robot, rpy, velocity, command, torque, row[F_COLUMNS.avg_error], row[F.heading_d], terms)
    value = reward.total(cfg, weights, terms)
    if alive:
        for k in range(terms.shape[0]):
            row[F.terms + k] += terms[k]
        row[F.total] += value
        ist[I.num_ticks] += 1
    ist[I.alive] = 1 if alive else 0
    return alive
