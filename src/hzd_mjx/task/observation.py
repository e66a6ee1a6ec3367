"""The robot state the controller and the reward see, read from a backend's MuJoCo arrays."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hzd_mjx.robot.names import Layout
from hzd_mjx.types import RobotState


def robot_state(layout: Layout, time_s: jax.Array, qpos: jax.Array, qvel: jax.Array, site_xpos: jax.Array,
                subtree_com: jax.Array) -> RobotState:
    """One robot's RobotState from qpos (nq,), qvel (nv,), site_xpos (nsite, 3), subtree_com (nbody, 3)."""
    qpos = jnp.asarray(qpos, jnp.float32)
    qvel = jnp.asarray(qvel, jnp.float32)
    return RobotState(
        time_s=jnp.asarray(time_s, jnp.float32),
        pelvis_pos=qpos[0:3],
        pelvis_quat=qpos[3:7],
        pelvis_linvel=qvel[0:3],
        pelvis_angvel=qvel[3:6],
        joint_q=qpos[layout.joint_qpos],
        joint_dq=qvel[layout.joint_qvel],
        foot_pos=jnp.asarray(site_xpos, jnp.float32)[layout.foot_sites],
        com_pos=jnp.asarray(subtree_com, jnp.float32)[layout.pelvis_body],
    )
