"""Joint PD tracking: the torque every physics step applies between control ticks."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hzd_mjx.types import PDTargets


def pd_torque(targets: PDTargets, q: jax.Array, dq: jax.Array, limit: jax.Array) -> jax.Array:
    """Joint-side motor torques (10,), N m: clip(kp (q_des - q) + kd (dq_des - dq) + tau_ff, -limit, limit).

    q, dq (10,): motor-joint positions and rates (`names.MOTOR_JOINTS` order); limit (10,): each
    motor's joint-side torque limit, gear * ctrl limit (`names.Layout.motor_torque_limit`).
    """
    tau = targets.kp * (targets.q_des - q) + targets.kd * (targets.dq_des - dq) + targets.tau_ff
    return jnp.clip(tau, -limit, limit)
