"""`hzd/regulators.py` compiled: foot placement (Eqs. 4, 5), torso (Eqs. 6, 7) and ankle (Eq. 8) regulation,
and turning, with the signs defined there. Scalars in, scalars out."""

from __future__ import annotations

import numba
import numpy as np

from hzd_mjx.hzd.regulators import PLACEMENT_PITCH_SIGN, PLACEMENT_ROLL_SIGN, TORSO_PITCH_SIGN, TORSO_ROLL_SIGN
from hzd_mjx.hzd.symmetry import LEG_JOINTS, PITCH_CHAIN
from hzd_mjx.kernel import frames
from hzd_mjx.kernel.util import clip

_CHAIN = np.array(PITCH_CHAIN, np.int64)
_NUM_LEG_JOINTS = len(LEG_JOINTS)


@numba.njit(cache=True, inline="always")
def foot_placement(kfp, v_mid, v_change, v_des):
    """Eqs. (4, 5): the swing-leg offsets (delta hip pitch, delta hip roll), rad.

    kfp (4,) = [Kpx, Kdx, Kpy, Kdy]; v_mid (2,) the heading-frame (vx, vy) over the first half of step k;
    v_change (2,) what the derivative terms see (v[k] - v[k-1], `kernel.controller` chooses it); v_des (2,)
    the command, m/s.
    """
    delta_pitch = kfp[0] * (v_mid[0] - v_des[0]) + kfp[1] * v_change[0]
    delta_roll = kfp[2] * (v_mid[1] - v_des[1]) + kfp[3] * v_change[1]
    return PLACEMENT_PITCH_SIGN * delta_pitch, PLACEMENT_ROLL_SIGN * delta_roll


@numba.njit(cache=True, inline="always")
def placement_ramp(tau, width):
    """(weight, d weight / d tau) of the foot-placement offsets: a smoothstep from tau = 0.5 to 0.5 + width."""
    s = clip((tau - 0.5) / width, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / width


@numba.njit(cache=True, inline="always")
def turn_delta(heading_d, yaw, yaw_rate, step_time_s, heading_gain, turn_max_rad):
    """`hzd.regulators.turn_delta`: the step's turn, rad: clip(yaw_rate T + heading_gain wrap(heading_d + yaw_rate T
    - yaw), +-turn_max_rad), T = step_time_s."""
    turn = yaw_rate * step_time_s
    error = frames.wrap_angle(heading_d + turn - yaw)
    return clip(turn + heading_gain * error, -turn_max_rad, turn_max_rad)


@numba.njit(cache=True, inline="always")
def turn_offsets(delta, tau):
    """`hzd.regulators.turn_offsets`: the hip-yaw offsets (stance, swing, d stance / d tau, d swing / d tau), rad,
    joint coordinates."""
    return delta * (0.5 - tau), delta * (tau - 0.5), -delta, delta


@numba.njit(cache=True, inline="always")
def torso_torques(kt, rpy, rpy_rate):
    """Eqs. (6, 7): feed-forward torques (stance hip roll, stance hip pitch), N m, towards zero roll and pitch.

    kt (4,) = [Kp_roll, Kd_roll, Kp_pitch, Kd_pitch]; rpy (3,), rpy_rate (3,) of the pelvis.
    """
    u_roll = kt[0] * rpy[0] + kt[1] * rpy_rate[0]
    u_pitch = kt[2] * rpy[1] + kt[3] * rpy_rate[1]
    return TORSO_ROLL_SIGN * u_roll, TORSO_PITCH_SIGN * u_pitch


@numba.njit(cache=True, inline="always")
def swing_ankle_target(pelvis_pitch, pelvis_pitch_rate, joint_q, joint_dq, swing, ankle_offset_rad):
    """Eq. (8): the swing foot joint's (position, velocity) targets that keep its blade level.

    joint_q, joint_dq (14,): all leg joints (`hzd.symmetry.LEG_JOINTS` per leg); swing: the swing side.
    """
    chain_q, chain_dq = 0.0, 0.0
    for k in range(_CHAIN.shape[0]):
        chain_q += joint_q[swing * _NUM_LEG_JOINTS + _CHAIN[k]]
        chain_dq += joint_dq[swing * _NUM_LEG_JOINTS + _CHAIN[k]]
    return pelvis_pitch - chain_q + ankle_offset_rad, pelvis_pitch_rate - chain_dq
