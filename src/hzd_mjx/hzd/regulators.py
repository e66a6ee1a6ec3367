"""The controller's feedback regulations (paper Section II-B): foot placement (Eqs. 4, 5), torso
(Eqs. 6, 7) and ankle (Eq. 8); beyond the paper, turning (`turn_delta`, `turn_offsets`). Pure functions of
arrays; signs follow Cassie's joint axes (all checked against MuJoCo in tests/test_controller.py).

Axes at the zero pose, in the pelvis frame: hip roll +x, hip yaw +z on both legs; hip pitch, knee,
shin, tarsus and foot along -y on both legs. Pelvis roll and pitch are ZYX Euler angles: positive roll
lifts the left side, positive pitch tips the pelvis forward (nose down).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hzd_mjx.hzd import frames

# A hip joint torque u acts on the thigh along the joint axis and on the pelvis with the opposite
# sign. With the stance foot on the ground the pelvis turns: a positive hip roll torque (axis +x)
# rolls the pelvis towards -x, a positive hip pitch torque (axis -y) pitches it forward (+y). So the
# righting torques are +K(phi) on hip roll and -K(theta) on hip pitch, for either leg.
TORSO_ROLL_SIGN = 1.0
TORSO_PITCH_SIGN = -1.0
# Increasing hip pitch swings the foot forward (+x); increasing hip roll moves it left (+y), on both
# legs. Stepping towards the velocity error stabilises, so both offsets carry a + sign.
PLACEMENT_PITCH_SIGN = 1.0
PLACEMENT_ROLL_SIGN = 1.0


def foot_placement(kfp: jax.Array, v_mid: jax.Array, v_change: jax.Array, v_des: jax.Array) -> jax.Array:
    """Eqs. (4, 5): swing-leg target offsets [delta hip pitch, delta hip roll], rad (2,), joint coordinates.

    kfp (4,) = [Kpx, Kdx, Kpy, Kdy]; v_mid (2,) = heading-frame (vx, vy) averaged over the first half
    of step k; v_change (2,) what the derivative terms see, v[k] - v[k-1] (`hzd.controller` chooses it);
    v_des (2,) the command, m/s.
    """
    kpx, kdx, kpy, kdy = kfp[0], kfp[1], kfp[2], kfp[3]
    # Eq. (4): foot placement, longitudinal, on the swing hip pitch.
    delta_pitch = kpx * (v_mid[0] - v_des[0]) + kdx * v_change[0]
    # Eq. (5): foot placement, lateral, on the swing hip roll.
    delta_roll = kpy * (v_mid[1] - v_des[1]) + kdy * v_change[1]
    return jnp.stack([PLACEMENT_PITCH_SIGN * delta_pitch, PLACEMENT_ROLL_SIGN * delta_roll])


def placement_ramp(tau: jax.Array, width: float) -> tuple[jax.Array, jax.Array]:
    """Weight of the foot-placement offsets over the step and its tau-derivative, both ().

    0 before mid-step (the offsets are computed at tau = 0.5), then a smoothstep 3s^2 - 2s^3 with
    s = (tau - 0.5) / width rising to 1 at tau = 0.5 + width, so the targets never jump.
    """
    s = jnp.clip((tau - 0.5) / width, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / width


def turn_delta(heading_d: jax.Array, yaw: jax.Array, yaw_rate: jax.Array, step_time_s: float, heading_gain: float,
               turn_max_rad: float) -> jax.Array:
    """The step's turn, rad (): clip(yaw_rate T + heading_gain wrap(heading_d + yaw_rate T - yaw), +-turn_max_rad)
    with T = step_time_s: the commanded yaw over the step plus a fraction of the heading error expected at its end.

    heading_d () the commanded heading now, rad; yaw () the pelvis yaw now, rad; yaw_rate () the commanded yaw
    rate, rad/s (+ counter-clockwise seen from above).
    """
    turn = yaw_rate * step_time_s
    error = frames.wrap_angle(heading_d + turn - yaw)
    return jnp.clip(turn + heading_gain * error, -turn_max_rad, turn_max_rad)


def turn_offsets(delta: jax.Array, tau: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The hip-yaw offsets that turn the pelvis by delta over a step, joint coordinates (both hip yaw axes +z):
    (stance o_st = delta (1/2 - tau), swing o_sw = delta (tau - 1/2), d o_st / d tau, d o_sw / d tau), rad.

    The planted stance hip yaw falls by delta over the step, which yaws the pelvis by +delta about the stance
    foot; the swing foot lands turned. At a swap the new stance leg starts at +delta/2, where the old swing
    leg ended, so a constant turn is continuous from step to step.
    """
    return delta * (0.5 - tau), delta * (tau - 0.5), -delta, delta


def torso_torques(kt: jax.Array, rpy: jax.Array, rpy_rate: jax.Array) -> jax.Array:
    """Eqs. (6, 7): feed-forward torques [stance hip roll, stance hip pitch], N m (2,), that right
    the torso towards phi_d = theta_d = 0 (zero desired rates).

    kt (4,) = [Kp_roll, Kd_roll, Kp_pitch, Kd_pitch]; rpy (3,) and rpy_rate (3,) of the pelvis.
    """
    # Eq. (6): torso roll.
    u_roll = kt[0] * (rpy[0] - 0.0) + kt[1] * (rpy_rate[0] - 0.0)
    # Eq. (7): torso pitch.
    u_pitch = kt[2] * (rpy[1] - 0.0) + kt[3] * (rpy_rate[1] - 0.0)
    return jnp.stack([TORSO_ROLL_SIGN * u_roll, TORSO_PITCH_SIGN * u_pitch])


def swing_ankle_target(
    pelvis_pitch: jax.Array,
    pelvis_pitch_rate: jax.Array,
    chain_q: jax.Array,
    chain_dq: jax.Array,
    ankle_offset_rad: float,
) -> tuple[jax.Array, jax.Array]:
    """Eq. (8): swing foot joint position and velocity targets that keep the foot blade level.

    Cassie's pitch-plane joints have parallel axes, so the blade's toe-up pitch in the world is
    -pelvis pitch + (hip pitch + knee + shin + tarsus + foot) - ankle_offset_rad (exact with zero hip
    roll and yaw and pelvis roll). chain_q, chain_dq (4,): the swing leg's hip pitch, knee, shin and
    tarsus angles (rad) and rates (rad/s). Returns (q_foot_des, dq_foot_des).
    """
    q_des = pelvis_pitch - jnp.sum(chain_q) + ankle_offset_rad
    dq_des = pelvis_pitch_rate - jnp.sum(chain_dq)
    return q_des, dq_des
