"""Pelvis orientation and heading-frame velocities from a `RobotState` (pure JAX)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

MIN_COS_PITCH = 0.05  # rpy_rates keeps cos(pitch) at least this


def wrap_angle(angle: jax.Array) -> jax.Array:
    """An angle (any shape), rad, wrapped to (-pi, pi]: angle - 2 pi round(angle / 2 pi), -pi moved to pi.
    Exact (the angle itself) inside (-pi, pi)."""
    wrapped = angle - 2.0 * jnp.pi * jnp.round(angle / (2.0 * jnp.pi))
    return jnp.where(wrapped <= -jnp.pi, wrapped + 2.0 * jnp.pi, wrapped)


def quat_to_rpy(quat: jax.Array) -> jax.Array:
    """Unit quaternion (w, x, y, z) -> ZYX Euler angles (roll phi, pitch theta, yaw psi), rad (3,).

    R = Rz(psi) Ry(theta) Rx(phi); positive pitch tips the pelvis's x axis (forward) down.
    """
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    roll = jnp.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def rpy_rates(rpy: jax.Array, angvel_local: jax.Array) -> jax.Array:
    """ZYX Euler angle rates (3,) from the body-frame angular velocity (3,), rad/s.

    Singular at |pitch| = 90 deg; cos(pitch) is kept >= MIN_COS_PITCH (the task ends long before).
    """
    roll, pitch = rpy[0], rpy[1]
    wx, wy, wz = angvel_local[0], angvel_local[1], angvel_local[2]
    cos_pitch = jnp.maximum(jnp.cos(pitch), MIN_COS_PITCH)
    s = wy * jnp.sin(roll) + wz * jnp.cos(roll)
    roll_rate = wx + s * jnp.sin(pitch) / cos_pitch
    pitch_rate = wy * jnp.cos(roll) - wz * jnp.sin(roll)
    yaw_rate = s / cos_pitch
    return jnp.stack([roll_rate, pitch_rate, yaw_rate])


def heading_velocity(linvel_world: jax.Array, yaw: jax.Array) -> jax.Array:
    """World linear velocity (3,) -> (vx, vy) in the heading frame (world rotated by yaw), m/s (2,)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vx, vy = linvel_world[0], linvel_world[1]
    return jnp.stack([c * vx + s * vy, -s * vx + c * vy])
