"""`hzd/frames.py` compiled: pelvis orientation and heading-frame velocity. Arrays are float64 views; each
function writes its result into `out`."""

from __future__ import annotations

import math

import numba
import numpy as np

from hzd_mjx.hzd.frames import MIN_COS_PITCH
from hzd_mjx.kernel.util import clip


@numba.njit(cache=True, inline="always")
def wrap_angle(angle):
    """`hzd.frames.wrap_angle`: angle, rad, wrapped to (-pi, pi] (exact inside (-pi, pi))."""
    wrapped = angle - 2.0 * math.pi * np.rint(angle / (2.0 * math.pi))
    return wrapped + 2.0 * math.pi if wrapped <= -math.pi else wrapped


@numba.njit(cache=True, inline="always")
def quat_to_rpy(quat, out):
    """Unit quaternion (w, x, y, z) (4,) -> ZYX Euler angles (roll, pitch, yaw) (3,), rad."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    out[0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[1] = math.asin(clip(2.0 * (w * y - z * x), -1.0, 1.0))
    out[2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@numba.njit(cache=True, inline="always")
def rpy_rates(rpy, angvel_local, out):
    """ZYX Euler angle rates (3,), rad/s, from rpy (3,) and the body-frame angular velocity (3,)."""
    roll, pitch = rpy[0], rpy[1]
    wx, wy, wz = angvel_local[0], angvel_local[1], angvel_local[2]
    cos_pitch = max(math.cos(pitch), MIN_COS_PITCH)
    s = wy * math.sin(roll) + wz * math.cos(roll)
    out[0] = wx + s * math.sin(pitch) / cos_pitch
    out[1] = wy * math.cos(roll) - wz * math.sin(roll)
    out[2] = s / cos_pitch


@numba.njit(cache=True, inline="always")
def heading_velocity(linvel_world, yaw, out):
    """World linear velocity (3,) -> (vx, vy) (2,) in the heading frame (world rotated by yaw), m/s."""
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = linvel_world[0], linvel_world[1]
    out[0] = c * vx + s * vy
    out[1] = -s * vx + c * vy


@numba.njit(cache=True)
def heading_velocities(linvel_world, yaw, out):
    """`heading_velocity` row by row: linvel_world (T, 3) m/s, yaw (T,) rad -> out (T, 2) m/s."""
    for t in range(yaw.shape[0]):
        heading_velocity(linvel_world[t], yaw[t], out[t])
