"""`hzd/controller.py` compiled: one tick of the HZD-inspired controller for one robot.

The controller state is the float row `row` and the int row `ist` (`kernel.state`, the fields of
`ControllerState`); `w` is the tick's scratch row; cfg the kernel's scalars (`core.KernelConfig`), tables its
arrays (`core.KernelTables`). The step clock and the commanded heading are float32, as the JAX tick's (the
same ticks swap legs and capture v[k], the heading does not drift apart over an episode); everything else
float64. The steps, their order and the equations are those of `hzd.controller.tick`, whose docstring explains
them (impact invariance, the end postures, the leaks, the lateral derivative, turning).
"""

from __future__ import annotations

import numba
import numpy as np

from hzd_mjx.hzd import symmetry as sym
from hzd_mjx.hzd.bezier import DEGREE, NUM_COEFFS
from hzd_mjx.hzd.params import ALPHA_FREE, KD, KFP, KT, NUM_FREE_COEFFS
from hzd_mjx.hzd.policy import MIRROR_SIGNS
from hzd_mjx.kernel import bezier, frames, observation as observation_lib, params, policy, regulators, symmetry
from hzd_mjx.kernel.state import F, F_COLUMNS, I, W

_MOTORS = np.array(sym.MOTOR_IN_JOINTS, np.int64)
OBS_SIGNS = np.asarray(MIRROR_SIGNS, np.float64)  # `hzd.policy.MIRROR_SIGNS` in float64, frozen by numba
_PAIR = 2
_XYZ = 3


@numba.njit(cache=True, inline="always")
def motor_joints(joint_q, joint_dq, q, dq):
    """The 10 motor joints' positions q and rates dq of the 14 leg joints."""
    for k in range(q.shape[0]):
        q[k] = joint_q[_MOTORS[k]]
        dq[k] = joint_dq[_MOTORS[k]]


@numba.njit(cache=True, inline="always")
def orientation(robot, w):
    """Pelvis (roll, pitch, yaw), their rates and the heading-frame (vx, vy) of robot (`observation.Robot`),
    into w's rpy, rates and velocity."""
    rpy = w[W.rpy]
    frames.quat_to_rpy(robot.pelvis_quat, rpy)
    frames.rpy_rates(rpy, robot.pelvis_angvel, w[W.rates])
    frames.heading_velocity(robot.pelvis_linvel, rpy[2], w[W.velocity])


@numba.njit(cache=True, inline="always")
def step_turn(cfg, q, stance, heading_d, yaw, yaw_rate, out):
    """A new step's turn (`regulators.turn_delta`), returned, and its start posture into out (10,): q less the
    turn offsets at tau = 0 on the hip yaws of this stance."""
    delta = regulators.turn_delta(heading_d, yaw, yaw_rate, cfg.step_time_s, cfg.heading_gain, cfg.turn_max_rad)
    start_stance, start_swing, _, _ = regulators.turn_offsets(delta, 0.0)
    out[:] = q
    out[symmetry.leg_motor_index(stance, sym.HIP_YAW)] -= start_stance
    out[symmetry.leg_motor_index(1 - stance, sym.HIP_YAW)] -= start_swing
    return delta


@numba.njit(cache=True)
def init_state(cfg, row, ist, robot, command, w):
    """`hzd.controller.init_state` into the rows (`state.FLOAT`, `state.INT`; the rollout totals zeroed, alive):
    right stance, a step beginning at robot.time_s (float32 clock), the step means at the robot's velocity, the
    commanded heading 0 and the first step's turn. command (3,): (vx, vy) m/s, yaw rate rad/s."""
    q = w[W.q]
    motor_joints(robot.joint_q, robot.joint_dq, q, w[W.dq])
    orientation(robot, w)
    velocity = w[W.velocity]
    row[:] = 0.0
    ist[:] = 0
    start_q = w[W.start_q]
    row[F.turn_delta] = step_turn(cfg, q, sym.RIGHT, 0.0, w[W.rpy][2], command[2], start_q)
    row[F.step_start_time_s] = np.float32(robot.time_s)
    row[F_COLUMNS.step_start_q] = start_q
    row[F_COLUMNS.step_mirror_q] = start_q
    for k in range(_PAIR):
        for at in (F.avg_velocity, F.avg_velocity_prev, F.mid_velocity, F.mid_velocity_prev):
            row[at + k] = velocity[k]
        row[F.avg_error + k] = velocity[k] - command[k]
    ist[I.stance] = sym.RIGHT
    ist[I.alive] = 1


@numba.njit(cache=True, inline="always")
def phase(cfg, row, t):
    """Eq. (3): tau = (t - t^-) / t_step, clipped to [0, 1], in float32."""
    elapsed = np.float32(t) - np.float32(row[F.step_start_time_s])
    return float(min(max(elapsed / np.float32(cfg.step_time_s), np.float32(0.0)), np.float32(1.0)))


@numba.njit(cache=True, inline="always")
def swap_due(cfg, row, stance, foot_pos, t):
    """The step is over at t: its time is up, or (`touchdown_swap`) the swing foot is down after mid-step.
    foot_pos (6,): left then right (x, y, z), m."""
    elapsed = np.float32(t) - np.float32(row[F.step_start_time_s])
    touchdown = (elapsed > np.float32(0.5 * cfg.step_time_s)
                 and foot_pos[_XYZ * (1 - stance) + 2] < cfg.touchdown_height_m)
    return elapsed >= np.float32(cfg.step_time_s - 0.5 * cfg.control_dt_s) or (cfg.touchdown_swap and touchdown)


@numba.njit(cache=True, inline="always")
def next_mirror_posture(cfg, row, captured, swing, q):
    """step_mirror_q of the step after a swap, in place: the measured q, or the nominal end posture (the
    mirror of step_mirror_q plus the foot-placement offsets where v[k] was taken) with the hip rolls' width
    and lean leaked."""
    mirror_q = row[F_COLUMNS.step_mirror_q]
    if not cfg.nominal_end:
        mirror_q[:] = q
        return
    symmetry.mirror(mirror_q)
    if captured:
        mirror_q[symmetry.leg_motor_index(swing, sym.HIP_PITCH)] += row[F.foot_offset]
        mirror_q[symmetry.leg_motor_index(swing, sym.HIP_ROLL)] += row[F.foot_offset + 1]
    if cfg.leak:
        left, right = symmetry.leg_motor_index(sym.LEFT, sym.HIP_ROLL), symmetry.leg_motor_index(sym.RIGHT, sym.HIP_ROLL)
        roll_left, roll_right = mirror_q[left], mirror_q[right]
        width = (1.0 - cfg.width_leak) * (0.5 * (roll_left - roll_right))
        lean = (1.0 - cfg.lean_leak) * (0.5 * (roll_left + roll_right))
        mirror_q[left] = lean + width
        mirror_q[right] = lean - width


@numba.njit(cache=True, inline="always")
def swap(cfg, row, ist, q, t, yaw, yaw_rate, start_q):
    """The legs swap roles at t: a new step starts at posture q (its turn fixed from the pelvis yaw, rad, and the
    commanded yaw rate, rad/s; start_q (10,) scratch for its start posture); the last step's means are taken."""
    num_samples = row[F.num_samples]
    n = max(num_samples, 1.0)
    row[F.turn_delta] = step_turn(cfg, q, 1 - ist[I.stance], row[F.heading_d], yaw, yaw_rate, start_q)
    next_mirror_posture(cfg, row, ist[I.mid_captured] != 0, 1 - ist[I.stance], start_q)
    row[F_COLUMNS.step_start_q] = start_q
    for k in range(_PAIR):
        row[F.avg_velocity_prev + k] = row[F.avg_velocity + k]
        if num_samples > 0:
            row[F.avg_velocity + k] = row[F.velocity_sum + k] / n
            row[F.avg_error + k] = row[F.error_sum + k] / n
        row[F.velocity_sum + k] = 0.0
        row[F.error_sum + k] = 0.0
    row[F.num_samples] = 0.0
    row[F.step_start_time_s] = t
    ist[I.stance] = 1 - ist[I.stance]
    ist[I.step_count] += 1
    ist[I.mid_captured] = 0


@numba.njit(cache=True, inline="always")
def accumulate(row, velocity, command):
    """This tick's velocity (2,) and its error against the command (2,) into the step's sums."""
    for k in range(_PAIR):
        row[F.velocity_sum + k] += velocity[k]
    for k in range(_PAIR):
        row[F.error_sum + k] += velocity[k] - command[k]
    row[F.num_samples] += 1.0


@numba.njit(cache=True, inline="always")
def observation(cfg, row, stance, command, rpy, rates, noise, input_low, input_span, out):
    """The policy's 12 inputs (`hzd.policy.INPUT_NAMES`) into out, normalised by `hzd.policy.input_ranges`
    (input_low, input_span = high - low); the yaw input the heading error, the yaw-rate input the yaw rate less
    the command's (3,); noise (12,) added to the raw inputs before the mirror in left stance (`mirror_observation`)."""
    out[0], out[1], out[2], out[3] = command[0], command[1], row[F.avg_velocity], row[F.avg_velocity + 1]
    out[4], out[5], out[6], out[7] = row[F.avg_error], row[F.avg_error + 1], rpy[0], rpy[1]
    out[8] = frames.wrap_angle(rpy[2] - row[F.heading_d])
    out[9], out[10], out[11] = rates[0], rates[1], rates[2] - command[2]
    for k in range(out.shape[0]):
        out[k] += noise[k]
    if cfg.mirror_observation and stance == sym.LEFT:
        for k in range(out.shape[0]):
            out[k] = out[k] * OBS_SIGNS[k]
    policy.normalise(out, input_low, input_span)


@numba.njit(cache=True, inline="always")
def capture_mid_step(cfg, row, ist, tau, kfp, command):
    """At mid-step, once per step: v[k], v[k-1] and the foot-placement offsets, Eqs. (4, 5)."""
    if not (tau >= 0.5 and ist[I.mid_captured] == 0):
        return
    v_mid = (row[F.velocity_sum] / row[F.num_samples], row[F.velocity_sum + 1] / row[F.num_samples])
    first = ist[I.step_count] == 0  # no step k-1 before the first: v[k] stands in for it
    v_prev = v_mid if first else (row[F.mid_velocity], row[F.mid_velocity + 1])
    change_y = (row[F.avg_velocity + 1] - row[F.avg_velocity_prev + 1] if cfg.step_means_derivative
                else v_mid[1] - v_prev[1])
    offset = regulators.foot_placement(kfp, v_mid, (v_mid[0] - v_prev[0], change_y), command)
    row[F.foot_offset], row[F.foot_offset + 1] = offset
    row[F.mid_velocity], row[F.mid_velocity + 1] = v_mid
    row[F.mid_velocity_prev], row[F.mid_velocity_prev + 1] = v_prev
    ist[I.mid_captured] = 1


@numba.njit(cache=True, inline="always")
def bezier_coefficients(row, stance, alpha_free, w):
    """The step's coefficients (8, 6) in role coordinates into w (row-major), returned: alpha[0] the
    step-start posture (Eq. 12), alpha[1..4] the policy's (alpha_free (8, 4) row-major), alpha[5] by impact
    invariance."""
    start, mirrored, end = w[W.start_role], w[W.mirror_role], w[W.end_role]
    symmetry.joints_to_role(row[F_COLUMNS.step_start_q], stance, start)
    symmetry.joints_to_role(row[F_COLUMNS.step_mirror_q], stance, mirrored)
    symmetry.swap_roles(mirrored, end)
    alpha = w[W.alpha]
    for r in range(sym.NUM_ROLE):
        alpha[NUM_COEFFS * r] = start[r]
        for k in range(NUM_FREE_COEFFS):
            alpha[NUM_COEFFS * r + 1 + k] = alpha_free[NUM_FREE_COEFFS * r + k]
        alpha[NUM_COEFFS * r + DEGREE] = end[r]
    return alpha


@numba.njit(cache=True, inline="always")
def joint_targets(cfg, row, joint_q, joint_dq, stance, tau, alpha, w):
    """Eqs. (2, 4, 5, 8): the targets q_des and dq_des (10,) in w: the Bezier curves on the legs of this
    stance, the swing ankle level, the stance ankle held, the foot-placement offsets ramped in, the turn offsets
    on the hip yaws."""
    swing, t_step = 1 - stance, cfg.step_time_s
    q_des, dq_des, role_q, role_dq = w[W.q_des], w[W.dq_des], w[W.role_q], w[W.role_dq]
    bezier.powers(tau, w[W.tau_powers], w[W.rest_powers])
    bezier.curves(alpha, t_step, w[W.tau_powers], w[W.rest_powers], role_q, role_dq)
    foot_q, foot_dq = regulators.swing_ankle_target(w[W.rpy][1], w[W.rates][1], joint_q, joint_dq, swing,
                                                    cfg.ankle_offset_rad)
    symmetry.role_to_joints(role_q, stance, q_des)
    symmetry.role_to_joints(role_dq, stance, dq_des)
    stance_foot, swing_foot = symmetry.leg_motor_index(stance, sym.FOOT), symmetry.leg_motor_index(swing, sym.FOOT)
    q_des[swing_foot], q_des[stance_foot] = foot_q, w[W.q][stance_foot]
    dq_des[swing_foot], dq_des[stance_foot] = foot_dq, 0.0
    weight, dweight = regulators.placement_ramp(tau, cfg.foot_placement_ramp)
    pitch_joint = symmetry.leg_motor_index(swing, sym.HIP_PITCH)
    roll_joint = symmetry.leg_motor_index(swing, sym.HIP_ROLL)
    q_des[pitch_joint] += weight * row[F.foot_offset]
    q_des[roll_joint] += weight * row[F.foot_offset + 1]
    dq_des[pitch_joint] += dweight / t_step * row[F.foot_offset]
    dq_des[roll_joint] += dweight / t_step * row[F.foot_offset + 1]
    stance_yaw, swing_yaw = symmetry.leg_motor_index(stance, sym.HIP_YAW), symmetry.leg_motor_index(swing, sym.HIP_YAW)
    turn_stance, turn_swing, dturn_stance, dturn_swing = regulators.turn_offsets(row[F.turn_delta], tau)
    q_des[stance_yaw] += turn_stance
    q_des[swing_yaw] += turn_swing
    dq_des[stance_yaw] += dturn_stance / t_step
    dq_des[swing_yaw] += dturn_swing / t_step


@numba.njit(cache=True, inline="always")
def gains(kp_base, kd_leg, kt, stance, w):
    """Eqs. (6, 7) and the PD gains into w: kp (kp_base (10,); the stance ankle passive), kd (kd_leg (5,) on
    both legs), tau_ff (the torso torques, gains kt (4,), on the stance hip roll and pitch)."""
    kp, kd, tau_ff = w[W.kp], w[W.kd], w[W.tau_ff]
    stance_foot = symmetry.leg_motor_index(stance, sym.FOOT)
    for k in range(kp.shape[0]):
        kp[k] = 0.0 if k == stance_foot else kp_base[k]
        kd[k] = 0.0 if k == stance_foot else kd_leg[k % sym.NUM_LEG_MOTORS]
        tau_ff[k] = 0.0
    u_roll, u_pitch = regulators.torso_torques(kt, w[W.rpy], w[W.rates])
    tau_ff[symmetry.leg_motor_index(stance, sym.HIP_ROLL)] = u_roll
    tau_ff[symmetry.leg_motor_index(stance, sym.HIP_PITCH)] = u_pitch


@numba.njit(cache=True, inline="always")
def tick(cfg, tables, theta, row, ist, robot, t, w):
    """Advances the controller to t and writes the PD targets (`hzd.types.PDTargets`: q_des, dq_des, kp, kd,
    tau_ff) into w. Reads robot (`observation.Robot`), and from w: rpy, rates, velocity, command and the policy
    inputs' noise."""
    kp, input_low, input_span = tables.kp, tables.input_low, tables.input_span
    output_low, output_span = tables.output_low, tables.output_span
    layer_sizes, bias_offset, kernel_offset = tables.layer_sizes, tables.bias_offset, tables.kernel_offset
    joint_q, joint_dq, foot_pos = robot.joint_q, robot.joint_dq, robot.foot_pos
    q, command, inputs, outputs = w[W.q], w[W.command], w[W.inputs], w[W.outputs]
    motor_joints(joint_q, joint_dq, q, w[W.dq])
    row[F.heading_d] = np.float32(row[F.heading_d]) + np.float32(command[2]) * np.float32(cfg.control_dt_s)
    if swap_due(cfg, row, ist[I.stance], foot_pos, t):
        swap(cfg, row, ist, q, t, w[W.rpy][2], command[2], w[W.start_q])
    stance = ist[I.stance]
    tau = phase(cfg, row, t)
    accumulate(row, w[W.velocity], command)
    observation(cfg, row, stance, command, w[W.rpy], w[W.rates], w[W.noise], input_low, input_span, inputs)
    policy.apply(theta, inputs, outputs, layer_sizes, bias_offset, kernel_offset)
    params.decode(outputs, output_low, output_span)
    capture_mid_step(cfg, row, ist, tau, outputs[KFP], command)
    alpha = bezier_coefficients(row, stance, outputs[ALPHA_FREE], w)
    joint_targets(cfg, row, joint_q, joint_dq, stance, tau, alpha, w)
    gains(kp, outputs[KD], outputs[KT], stance, w)


@numba.njit(cache=True)
def tick_robot(cfg, tables, theta, row, ist, robot_row, time_s, command, w):
    """`hzd.controller.tick` for a robot given as a row (`state.ROBOT`) at time_s (s) and a command (3,) (vx, vy
    m/s, yaw rate rad/s):
    `orientation`, then `tick`, without observation noise. The PD targets go into w (the export's entry point)."""
    robot = observation_lib.robot_of_row(time_s, robot_row)
    orientation(robot, w)
    w[W.noise] = 0.0
    w[W.command][0], w[W.command][1], w[W.command][2] = command[0], command[1], command[2]
    tick(cfg, tables, theta, row, ist, robot, time_s, w)
