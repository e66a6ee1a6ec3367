"""`hzd/symmetry.py` compiled: role coordinates, the role swap and the mirror T of Eq. (11).

Motor joints (10,) are the left leg's 5 then the right leg's; role coordinates (8,) are
[stance hip roll, yaw, pitch, knee, swing hip roll, yaw, pitch, knee] as if the right leg were stance
(`hzd.symmetry.ROLE_NAMES`). T swaps the legs and flips hip roll and yaw (`hzd.symmetry.MIRROR_SIGNS`).
"""

from __future__ import annotations

import numba
import numpy as np

from hzd_mjx.hzd.symmetry import MIRROR_SIGNS, NUM_LEG_MOTORS, NUM_ROLE_PER_LEG, RIGHT

FLIP = np.asarray(MIRROR_SIGNS, np.float64)  # `hzd.symmetry.MIRROR_SIGNS` in float64, frozen by numba
_L, _R = NUM_LEG_MOTORS, NUM_ROLE_PER_LEG


@numba.njit(cache=True, inline="always")
def leg_motor_index(side, joint):
    """Index in the 10 motor joints of `joint` (hzd.symmetry.HIP_ROLL ...) on leg `side`."""
    return side * _L + joint


@numba.njit(cache=True, inline="always")
def mirror(q):
    """q <- T q, in place, for one motor-joint vector (10,)."""
    for j in range(_L):
        left, right = q[j], q[_L + j]
        q[j], q[_L + j] = FLIP[j] * right, FLIP[j] * left


@numba.njit(cache=True, inline="always")
def joints_to_role(q, stance, role):
    """Motor joints q (10,) -> role coordinates role (8,) for stance side `stance`."""
    for j in range(_R):
        if stance == RIGHT:
            role[j], role[_R + j] = q[_L + j], q[j]
        else:  # the mirrored robot's, whose right leg is stance
            role[j], role[_R + j] = FLIP[j] * q[j], FLIP[j] * q[_L + j]


@numba.njit(cache=True, inline="always")
def role_to_joints(role, stance, q):
    """Role coordinates (8,) -> the motor joints q (10,) of stance side `stance`, the feet left as they are
    (inverse of joints_to_role on the non-foot joints)."""
    for j in range(_R):
        if stance == RIGHT:
            q[j], q[_L + j] = role[_R + j], role[j]
        else:
            q[j], q[_L + j] = FLIP[j] * role[j], FLIP[j] * role[_R + j]


@numba.njit(cache=True, inline="always")
def swap_roles(role, out):
    """The role coordinates (8,) of the same posture after the legs swap roles: [st, sw] -> [F sw, F st]."""
    for j in range(_R):
        out[j] = FLIP[j] * role[_R + j]
        out[_R + j] = FLIP[j] * role[j]
