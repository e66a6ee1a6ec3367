"""`task/reward.py` compiled: Eqs. (13, 14), the 8 per-tick terms and the 2 step terms, each
exp(-scale * error^2) in [0, 1], in `core.TASK_TERMS` order. cfg: the kernel's scalars (`core.KernelConfig`:
RewardConfig's scales and targets).

The terms take what the tick has already computed: rpy (3,) and the heading-frame velocity (2,) of the
pelvis (`kernel.frames`), the command (3,) (vx, vy m/s, yaw rate rad/s), the PD torque (10,), the commanded
heading, rad; robot: `observation.Robot`.
"""

from __future__ import annotations

import math

import numba

from hzd_mjx.hzd.symmetry import NUM_MOTORS
from hzd_mjx.kernel import frames

_NUM_MOTORS = float(NUM_MOTORS)


@numba.njit(cache=True, inline="always")
def _kernel(scale, squared_error):
    return math.exp(-scale * squared_error)


@numba.njit(cache=True, inline="always")
def vx_tracking(cfg, velocity, command):
    return _kernel(cfg.vx_scale, (velocity[0] - command[0]) ** 2)


@numba.njit(cache=True, inline="always")
def vy_tracking(cfg, velocity, command):
    return _kernel(cfg.vy_scale, (velocity[1] - command[1]) ** 2)


@numba.njit(cache=True, inline="always")
def pelvis_height(cfg, pelvis_pos):
    return _kernel(cfg.height_scale, (pelvis_pos[2] - cfg.height_target_m) ** 2)


@numba.njit(cache=True, inline="always")
def torque_effort(cfg, torque):
    """The mean squared joint torque, N m."""
    squares = 0.0
    for k in range(torque.shape[0]):
        squares += torque[k] * torque[k]
    return _kernel(cfg.torque_scale, squares / _NUM_MOTORS)


@numba.njit(cache=True, inline="always")
def centre_of_mass(cfg, foot_pos, com_pos):
    """The COM's horizontal distance from the feet's midpoint (foot_pos (6,): left then right (x, y, z))."""
    mid_x, mid_y = 0.5 * (foot_pos[0] + foot_pos[3]), 0.5 * (foot_pos[1] + foot_pos[4])
    return _kernel(cfg.com_scale, (com_pos[0] - mid_x) ** 2 + (com_pos[1] - mid_y) ** 2)


@numba.njit(cache=True, inline="always")
def orientation(cfg, rpy, heading_d):
    """Roll and pitch, and the heading error wrap(yaw - heading_d) (heading_d the commanded heading, rad)."""
    yaw_error = frames.wrap_angle(rpy[2] - heading_d)
    squares = rpy[0] * rpy[0] + rpy[1] * rpy[1] + rpy[2] * rpy[2]
    return _kernel(cfg.orientation_scale, squares + (yaw_error * yaw_error - rpy[2] * rpy[2]))


@numba.njit(cache=True, inline="always")
def angular_velocity(cfg, angvel, yaw_rate):
    """The body-frame angular velocity, its z component against the commanded yaw rate (rad/s)."""
    squares = angvel[0] * angvel[0] + angvel[1] * angvel[1] + angvel[2] * angvel[2]
    return _kernel(cfg.angvel_scale, squares + yaw_rate * (yaw_rate - 2.0 * angvel[2]))


@numba.njit(cache=True, inline="always")
def foot_distance(cfg, foot_pos, rpy):
    """The feet's lateral distance in the heading frame against foot_distance_target_m."""
    dx, dy = foot_pos[0] - foot_pos[3], foot_pos[1] - foot_pos[4]  # left - right
    lateral = -math.sin(rpy[2]) * dx + math.cos(rpy[2]) * dy
    return _kernel(cfg.foot_distance_scale, (lateral - cfg.foot_distance_target_m) ** 2)


@numba.njit(cache=True, inline="always")
def step_terms(cfg, step_error):
    """(step_vx, step_vy) of the last completed step's mean velocity error (2,), m/s."""
    return (_kernel(cfg.step_velocity_scale, step_error[0] ** 2),
            _kernel(cfg.step_velocity_scale, step_error[1] ** 2))


@numba.njit(cache=True, inline="always")
def reward_terms(cfg, robot, rpy, velocity, command, torque, step_error, heading_d, out):
    """All 10 terms into out (10,); heading_d the commanded heading, rad."""
    pelvis_pos, angvel, foot_pos, com_pos = robot.pelvis_pos, robot.pelvis_angvel, robot.foot_pos, robot.com_pos
    out[0] = vx_tracking(cfg, velocity, command)
    out[1] = vy_tracking(cfg, velocity, command)
    out[2] = pelvis_height(cfg, pelvis_pos)
    out[3] = torque_effort(cfg, torque)
    out[4] = centre_of_mass(cfg, foot_pos, com_pos)
    out[5] = orientation(cfg, rpy, heading_d)
    out[6] = angular_velocity(cfg, angvel, command[2])
    out[7] = foot_distance(cfg, foot_pos, rpy)
    out[8], out[9] = step_terms(cfg, step_error)


@numba.njit(cache=True, inline="always")
def total(cfg, weights, terms):
    """Eq. (13): alive_bonus + weights (10,) . terms (10,)."""
    reward = cfg.alive_bonus
    for k in range(terms.shape[0]):
        reward += weights[k] * terms[k]
    return reward
