"""Eqs. (13, 14): r = w^T r with 8 named terms, each exp(-scale * error^2) in [0, 1].

A command is (vx, vy, yaw_rate); with turning the orientation term scores the heading error
wrap(yaw - heading_d) against the commanded heading heading_d, and the angular-velocity term the yaw rate
against the command's (both as the paper's with a zero yaw rate).

`TERMS` pairs each term name with its function; `RewardConfig` has a weight field of the same name
(a test checks the one-to-one match). Every term is a pure function of one robot's state.
`step_terms` (beyond the paper, weights 0 by default) score the controller's per-step mean velocity
error instead: the walking task (`task.core`) appends them, in `RewardConfig.STEP_TERMS` order.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from hzd_mjx.config import RewardConfig
from hzd_mjx.hzd import frames
from hzd_mjx.types import RobotState

TermFn = Callable[[RewardConfig, RobotState, jax.Array, jax.Array, jax.Array], jax.Array]


def _kernel(scale: float, squared_error: jax.Array) -> jax.Array:
    return jnp.exp(-scale * squared_error)


def _heading(robot: RobotState) -> tuple[jax.Array, jax.Array]:
    rpy = frames.quat_to_rpy(robot.pelvis_quat)
    return rpy, frames.heading_velocity(robot.pelvis_linvel, rpy[2])


def vx_tracking(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                heading_d: jax.Array) -> jax.Array:
    """Longitudinal velocity (heading frame) against the command."""
    _, velocity = _heading(robot)
    return _kernel(cfg.vx_scale, (velocity[0] - command[0]) ** 2)


def vy_tracking(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                heading_d: jax.Array) -> jax.Array:
    """Lateral velocity (heading frame) against the command."""
    _, velocity = _heading(robot)
    return _kernel(cfg.vy_scale, (velocity[1] - command[1]) ** 2)


def pelvis_height(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                  heading_d: jax.Array) -> jax.Array:
    return _kernel(cfg.height_scale, (robot.pelvis_pos[2] - cfg.height_target_m) ** 2)


def torque_effort(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                  heading_d: jax.Array) -> jax.Array:
    """Energy: the mean squared joint torque (10 motors), N m."""
    return _kernel(cfg.torque_scale, jnp.mean(torque**2))


def centre_of_mass(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                   heading_d: jax.Array) -> jax.Array:
    """The COM's horizontal distance from the midpoint of the feet."""
    midpoint = jnp.mean(robot.foot_pos[:, :2], axis=0)
    return _kernel(cfg.com_scale, jnp.sum((robot.com_pos[:2] - midpoint) ** 2))


def orientation(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                heading_d: jax.Array) -> jax.Array:
    """Upright, heading kept: roll^2 + pitch^2 + wrap(yaw - heading_d)^2 (heading_d the commanded heading, rad)."""
    rpy, _ = _heading(robot)
    yaw_error = frames.wrap_angle(rpy[2] - jnp.asarray(heading_d, rpy.dtype))
    # The paper's sum with the yaw's square swapped for the heading error's: the same numbers where they are equal.
    return _kernel(cfg.orientation_scale, jnp.sum(rpy**2) + (yaw_error**2 - rpy[2] ** 2))


def angular_velocity(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                     heading_d: jax.Array) -> jax.Array:
    """The pelvis' angular velocity (body frame), its z component against the commanded yaw rate command[2]."""
    angvel, yaw_rate = robot.pelvis_angvel, command[2].astype(robot.pelvis_angvel.dtype)
    # |w|^2 with wz^2 swapped for (wz - yaw_rate)^2 = wz^2 + yaw_rate (yaw_rate - 2 wz): the paper's numbers at yaw_rate 0.
    return _kernel(cfg.angvel_scale, jnp.sum(angvel**2) + yaw_rate * (yaw_rate - 2.0 * angvel[2]))


def foot_distance(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                  heading_d: jax.Array) -> jax.Array:
    """Lateral distance between the feet (heading frame) against a hip-width target."""
    rpy, _ = _heading(robot)
    delta = robot.foot_pos[0, :2] - robot.foot_pos[1, :2]
    lateral = -jnp.sin(rpy[2]) * delta[0] + jnp.cos(rpy[2]) * delta[1]
    return _kernel(cfg.foot_distance_scale, (lateral - cfg.foot_distance_target_m) ** 2)


TERMS: dict[str, TermFn] = {
    "vx": vx_tracking,
    "vy": vy_tracking,
    "height": pelvis_height,
    "torque": torque_effort,
    "com": centre_of_mass,
    "orientation": orientation,
    "angvel": angular_velocity,
    "foot_distance": foot_distance,
}


def reward_terms(cfg: RewardConfig, robot: RobotState, command: jax.Array, torque: jax.Array,
                 heading_d: jax.Array | float = 0.0) -> jax.Array:
    """(8,) the unweighted terms, in `RewardConfig.TERMS` order. command (3,): (vx, vy) m/s, yaw rate rad/s;
    torque (10,) N m; heading_d () the commanded heading, rad (`ControllerState.heading_d`)."""
    command = jnp.asarray(command)
    if command.shape != (3,):
        raise ValueError(f"reward: expected a command (vx, vy, yaw_rate) of shape (3,), got {command.shape}")
    heading_d = jnp.asarray(heading_d)
    return jnp.stack([TERMS[name](cfg, robot, command, torque, heading_d) for name in RewardConfig.TERMS])


def weight_vector(cfg: RewardConfig, names: tuple[str, ...] = RewardConfig.TERMS) -> jax.Array:
    """The weights of the named terms, in that order (default: the paper's 8, `RewardConfig.TERMS`)."""
    return jnp.array([getattr(cfg, name) for name in names], jnp.float32)


def step_terms(cfg: RewardConfig, step_error: jax.Array) -> jax.Array:
    """(2,) [step_vx, step_vy]: exp(-step_velocity_scale * e^2) of the last completed step's mean
    velocity error e (2,) = (vx, vy) - command, m/s (`ControllerState.avg_error`)."""
    return _kernel(cfg.step_velocity_scale, jnp.asarray(step_error) ** 2)
