"""`task/termination.py` compiled: Eq. (15), early termination when the robot has fallen or its feet cross.
cfg: the kernel's scalars (`core.KernelConfig`)."""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True, inline="always")
def tilted(cfg, rpy):
    """|roll|, |pitch| or |yaw| (rpy (3,), rad) >= max_abs_angle_rad."""
    limit = cfg.max_abs_angle_rad
    return abs(rpy[0]) >= limit or abs(rpy[1]) >= limit or abs(rpy[2]) >= limit


@numba.njit(cache=True, inline="always")
def height_out_of_range(cfg, pelvis_pos):
    """Pelvis height (pelvis_pos (3,), m) outside (pelvis_height_low_m, pelvis_height_high_m)."""
    z = pelvis_pos[2]
    return z <= cfg.pelvis_height_low_m or z >= cfg.pelvis_height_high_m


@numba.njit(cache=True, inline="always")
def feet_too_close(cfg, foot_pos):
    """The feet (foot_pos (6,): left then right (x, y, z), m) closer than min_foot_distance_m."""
    dx, dy, dz = foot_pos[0] - foot_pos[3], foot_pos[1] - foot_pos[4], foot_pos[2] - foot_pos[5]
    return math.sqrt(dx * dx + dy * dy + dz * dz) < cfg.min_foot_distance_m


@numba.njit(cache=True, inline="always")
def terminated(cfg, rpy, pelvis_pos, foot_pos):
    """Any rule of Eq. (15) broken; rpy (3,): the pelvis's `frames.quat_to_rpy`. Every rule is evaluated, as
    in the JAX twin."""
    broken_tilt, broken_height = tilted(cfg, rpy), height_out_of_range(cfg, pelvis_pos)
    broken_feet = feet_too_close(cfg, foot_pos)
    return broken_tilt or broken_height or broken_feet
