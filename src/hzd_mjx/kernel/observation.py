"""`task/observation.py` compiled: one robot's state read from its MuJoCo arrays."""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from hzd_mjx.kernel.state import ROBOT_COLUMNS, W
from hzd_mjx.kernel.util import finite_or_zero

_XYZ = 3


class Robot(NamedTuple):
    """`hzd_mjx.types.RobotState` as float64 views (of qpos and qvel, or of the scratch row)."""

    time_s: float  # the tick's clock, s
    pelvis_pos: np.ndarray  # (3,) m, world frame
    pelvis_quat: np.ndarray  # (4,) (w, x, y, z)
    pelvis_linvel: np.ndarray  # (3,) m/s, world frame
    pelvis_angvel: np.ndarray  # (3,) rad/s, pelvis frame
    joint_q: np.ndarray  # (14,) rad, `hzd.symmetry.LEG_JOINTS` of the left leg, then the right
    joint_dq: np.ndarray  # (14,) rad/s
    foot_pos: np.ndarray  # (6,) m, the left then the right foot site's (x, y, z): foot_pos[3 side + axis]
    com_pos: np.ndarray  # (3,) m, the pelvis subtree's centre of mass


@numba.njit(cache=True, inline="always")
def robot_state(cfg, tables, time_s, qpos, qvel, site_xpos, subtree_com, w):
    """The `Robot` of qpos (nq,), qvel (nv,), site_xpos (nsite, 3) and subtree_com (nbody, 3), by the model's
    indices (`core.KernelTables`, cfg.pelvis_body); the joints, feet and centre of mass are copied into the
    scratch row w, the kinematics' non-finite values read as 0."""
    joint_qpos, joint_qvel, foot_sites, pelvis = tables.joint_qpos, tables.joint_qvel, tables.foot_sites, cfg.pelvis_body
    joint_q, joint_dq = w[W.joint_q], w[W.joint_dq]
    for k in range(joint_q.shape[0]):
        joint_q[k] = qpos[joint_qpos[k]]
        joint_dq[k] = qvel[joint_qvel[k]]
    foot_pos = w[W.foot_pos]
    for side in range(2):
        for axis in range(_XYZ):
            foot_pos[_XYZ * side + axis] = finite_or_zero(site_xpos[foot_sites[side], axis])
    com_pos = w[W.com_pos]
    for axis in range(_XYZ):
        com_pos[axis] = finite_or_zero(subtree_com[pelvis, axis])
    return Robot(time_s, qpos[0:3], qpos[3:7], qvel[0:3], qvel[3:6], joint_q, joint_dq, foot_pos, com_pos)


@numba.njit(cache=True, inline="always")
def robot_of_row(time_s, v):
    """The `Robot` whose arrays are views of v (`state.ROBOT.size`,), a RobotState packed by `state.ROBOT`."""
    c = ROBOT_COLUMNS
    return Robot(time_s, v[c.pelvis_pos], v[c.pelvis_quat], v[c.pelvis_linvel], v[c.pelvis_angvel], v[c.joint_q],
                 v[c.joint_dq], v[c.foot_pos], v[c.com_pos])
