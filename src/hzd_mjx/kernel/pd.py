"""`hzd/pd.py` compiled: the joint PD torque the reward's effort term scores."""

from __future__ import annotations

import numba

from hzd_mjx.kernel.util import clip


@numba.njit(cache=True, inline="always")
def pd_torque(q_des, dq_des, kp, kd, tau_ff, q, dq, limit, out):
    """Motor torques out (10,), N m: clip(kp (q_des - q) + kd (dq_des - dq) + tau_ff, -limit, limit); every
    argument (10,), the targets as `hzd.types.PDTargets`."""
    for k in range(out.shape[0]):
        out[k] = clip(kp[k] * (q_des[k] - q[k]) + kd[k] * (dq_des[k] - dq[k]) + tau_ff[k], -limit[k], limit[k])
