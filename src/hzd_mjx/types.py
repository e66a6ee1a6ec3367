"""Pytrees shared by the controller, the task and the physics backends (one environment each)."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class RobotState:
    """What the controller and the reward see of one robot at one instant.

    Supplied by a physics backend from MuJoCo's state and kinematics; all world-frame unless noted.
    Joint vectors follow `robot.names.JOINTS` (left leg then right, LEG_JOINTS order).
    """

    time_s: jax.Array  # () simulated time since the episode began, s
    pelvis_pos: jax.Array  # (3,) m
    pelvis_quat: jax.Array  # (4,) w, x, y, z
    pelvis_linvel: jax.Array  # (3,) world frame, m/s
    pelvis_angvel: jax.Array  # (3,) pelvis (local) frame, rad/s
    joint_q: jax.Array  # (14,) rad
    joint_dq: jax.Array  # (14,) rad/s
    foot_pos: jax.Array  # (2, 3) left, right foot-blade points, m
    com_pos: jax.Array  # (3,) whole-robot centre of mass, m


@struct.dataclass
class PDTargets:
    """What the PD loops track until the next control tick, per motor joint (`names.MOTOR_JOINTS`).

    The joint torque at every physics step is
        clip(kp * (q_des - q) + kd * (dq_des - dq) + tau_ff, -limit, +limit)
    (see `hzd.pd.pd_torque`); backends realise it inside MuJoCo or in JAX, with the same result.
    """

    q_des: jax.Array  # (10,) rad
    dq_des: jax.Array  # (10,) rad/s
    kp: jax.Array  # (10,) N m / rad
    kd: jax.Array  # (10,) N m s / rad
    tau_ff: jax.Array  # (10,) N m, joint side
