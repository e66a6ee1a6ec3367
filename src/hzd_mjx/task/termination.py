"""Eq. (15): early termination when the robot has fallen or its feet cross."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hzd_mjx.config import EnvConfig
from hzd_mjx.hzd import frames
from hzd_mjx.types import RobotState


def tilted(cfg: EnvConfig, robot: RobotState) -> jax.Array:
    """|roll|, |pitch| or |yaw| >= max_abs_angle_rad (0.5 in the paper)."""
    return jnp.any(jnp.abs(frames.quat_to_rpy(robot.pelvis_quat)) >= cfg.max_abs_angle_rad)


def height_out_of_range(cfg: EnvConfig, robot: RobotState) -> jax.Array:
    """Pelvis height outside (0.75, 1.1) m."""
    low, high = cfg.pelvis_height_range_m
    z = robot.pelvis_pos[2]
    return (z <= low) | (z >= high)


def feet_too_close(cfg: EnvConfig, robot: RobotState) -> jax.Array:
    """The feet closer than min_foot_distance_m (0.05 m)."""
    return jnp.linalg.norm(robot.foot_pos[0] - robot.foot_pos[1]) < cfg.min_foot_distance_m


RULES = {"tilted": tilted, "height": height_out_of_range, "feet_too_close": feet_too_close}


def terminated(cfg: EnvConfig, robot: RobotState) -> jax.Array:
    """() bool: any rule of Eq. (15) broken."""
    return tilted(cfg, robot) | height_out_of_range(cfg, robot) | feet_too_close(cfg, robot)
