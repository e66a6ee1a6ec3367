"""One tick of the HZD-inspired controller for ONE environment (pure JAX; jit- and vmap-able).

Per tick (the policy rate, e.g. 1 kHz):
  0. advance the commanded heading heading_d by the commanded yaw rate times dt;
  1. swap legs when the step is over: tau reaches 1 (Eq. 3, time-based as in the paper) or, with
     `touchdown_swap`, the swing foot touches down once tau > 0.5; record the step-start posture
     (alpha[0], Eq. 12), the step's mean velocities and the step's turn (below);
  2. evaluate the policy on the 12-number reduced state and decode its 45 outputs (Eqs. 9, 10);
  3. at mid-step (tau = 0.5) take v[k], the mean heading-frame velocity over the step's first half,
     and compute the foot-placement offsets (Eqs. 4, 5), ramped in over the second half;
  4. Bezier targets (Eq. 2) in role coordinates -> joints of the current stance (Eq. 11), swing
     ankle level (Eq. 8), stance ankle passive, torso torques on the stance hip (Eqs. 6, 7);
  5. return the PD targets the physics backend tracks until the next tick (`hzd.pd.pd_torque`).

Impact invariance (Section III-C; our reading): a step must end in the posture that, once the legs
swap roles, is the posture the step began with, so that the constraints stay consistent from step to
step. In role coordinates a swap maps [stance, swing] to [F swing, F stance] (F flips hip roll and
yaw, `symmetry.swap_roles`), so alpha_st[5] = F alpha_sw[0] and alpha_sw[5] = F alpha_st[0]: for hip
pitch and knee the swing leg ends where the stance leg began and vice versa; hip roll and yaw end at
the mirrored values. The feet have no Bezier curves (Eq. 8 and a passive stance ankle).
Which "began with" is `cfg.step_end_posture`: "measured", the joints measured at the step's start (=
alpha[0]); "nominal", the previous step's desired end posture (its alpha[5] plus the foot-placement
offsets). With "measured" a tracking error at touchdown (a loaded knee bent further than its target)
becomes the next steps' end postures, and such errors add up over the steps; with "nominal" only the
foot-placement offsets carry from step to step (so the swing hip pitch and roll integrate them), and
alpha[0] still starts every step where the joints are. Of the two hip rolls (r_left, r_right) of the
carried posture, the mirror keeps the width w = (r_left - r_right) / 2 and flips the sideways lean
(r_left + r_right) / 2, so the roll offsets add up in w (see below). `cfg.width_leak` removes that
fraction of w at each swap: where each step's offset adds d to w, w settles at (1 - width_leak) d /
(2 width_leak) instead of growing without bound. `cfg.lean_leak` does the same to the lean, which damps
a lean that alternates from step to step.

Mid-step velocities: v[k] is taken once per step, when tau first reaches 0.5; v[k-1] is rolled at that
moment (not at the swap), which is equivalent. In the first step there is no v[k-1] and v[k] stands
in for it, so the derivative terms of Eqs. (4, 5) start at zero.

Lateral derivative term (`cfg.lateral_derivative`): "mid_step" differences the mid-step velocities,
v_y[k] - v_y[k-1], as Eq. (4) does; "step_means" differences the mean lateral velocities of the last two
completed steps instead (the proportional term keeps v_y[k]). Why it matters: under the mirror of
impact invariance hip roll flips sign, so the roll offsets of consecutive steps cancel in their common
part and add up in their alternating part, which is the step width. The width therefore settles where
the alternating part of what Eq. (5) sees is zero. With "mid_step" that is the first half of each step,
and the per-step means can still alternate (the pelvis swings a few cm further to each side than it
returns); with "step_means" the derivative term integrates exactly that alternation into the width, until
the per-step means, which the evaluation scores, stop alternating.

Turning (beyond the paper): a command is (vx, vy, yaw_rate) (m/s, m/s, rad/s; + counter-clockwise seen from
above). heading_d, the commanded heading, is 0 at `init_state` (an episode starts facing world +x, yaw 0)
and integrates the yaw rate. The policy's yaw input is the heading error wrap(yaw - heading_d) and its yaw-rate
input (yaw rate - commanded yaw rate); with a zero yaw rate both are the measured ones. At each swap (and at
init) the step's turn delta = `regulators.turn_delta` is fixed: the commanded yaw over the step plus
`heading_gain` times the heading error expected at its end, clipped to +-`turn_max_rad`. The hip yaws then get
`regulators.turn_offsets` in joint coordinates, after the role mapping (stance delta (1/2 - tau), swing
delta (tau - 1/2)): the planted stance hip yaw falls by delta, which turns the pelvis by +delta. The Bezier
curves stay those of a straight gait: the offsets at tau = 0 are taken off the measured step-start hip yaws
before they become alpha[0] (`step_start_q`, and the measured step-end posture), and the nominal end posture
carries none, so q_des at tau = 0 is the measured posture. With a zero turn everything is as without it.

Averaged velocities (policy inputs): per-step means. `avg_velocity` and `avg_error` are the means of
the heading-frame (vx, vy) and of (v - command) over the last completed step, updated at each swap
(at the start, the initial velocity and its error).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.config import ControllerConfig, PolicyConfig
from hzd_mjx.hzd import frames, regulators, symmetry
from hzd_mjx.hzd.bezier import bezier, bezier_derivative
from hzd_mjx.hzd.params import NUM_OUTPUTS, ControllerParams, decode
from hzd_mjx.types import PDTargets, RobotState

_MOTORS = jnp.array(symmetry.MOTOR_IN_JOINTS)
_NUM_LEG_JOINTS = len(symmetry.LEG_JOINTS)
_CHAIN = jnp.array(symmetry.PITCH_CHAIN)  # Eq. (8)'s joints within one leg's 7


@struct.dataclass
class ControllerState:
    """What the controller remembers between ticks, for one robot."""

    stance: jax.Array  # () int32, stance side: symmetry.LEFT (0) or symmetry.RIGHT (1)
    step_start_time_s: jax.Array  # () s, t^- of Eq. (3)
    step_start_q: jax.Array  # (10,) rad, motor joints at the step's start less the turn offsets at tau = 0: alpha[0], Eq. (12)
    step_mirror_q: jax.Array  # (10,) rad, the posture whose role swap ends the step (alpha[5]; module docstring)
    step_count: jax.Array  # () int32, leg swaps so far
    velocity_sum: jax.Array  # (2,) m/s, sum of heading-frame (vx, vy) over this step's ticks
    error_sum: jax.Array  # (2,) m/s, sum of (v - command) over this step's ticks
    num_samples: jax.Array  # () ticks summed in this step
    avg_velocity: jax.Array  # (2,) m/s, mean (vx, vy) over the last completed step (policy input)
    avg_error: jax.Array  # (2,) m/s, mean (v - command) over the last completed step (policy input)
    avg_velocity_prev: jax.Array  # (2,) m/s, mean (vx, vy) over the step before that
    mid_velocity: jax.Array  # (2,) m/s, v[k]: mean (vx, vy) over the first half of the latest step
    mid_velocity_prev: jax.Array  # (2,) m/s, v[k-1]
    mid_captured: jax.Array  # () bool, v[k] already taken in this step
    foot_offset: jax.Array  # (2,) rad, [swing hip pitch, swing hip roll] offsets, Eqs. (4, 5)
    heading_d: jax.Array  # () rad, the commanded heading: 0 at init_state, + yaw_rate dt every tick (unwrapped)
    turn_delta: jax.Array  # () rad, this step's turn (`regulators.turn_delta`), fixed at the swap
    params: ControllerParams  # latest decoded policy outputs


def _motor(robot: RobotState) -> tuple[jax.Array, jax.Array]:
    return robot.joint_q[_MOTORS], robot.joint_dq[_MOTORS]


def _orientation(robot: RobotState) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Pelvis (roll, pitch, yaw), their rates, and the heading-frame (vx, vy)."""
    rpy = frames.quat_to_rpy(robot.pelvis_quat)
    rates = frames.rpy_rates(rpy, robot.pelvis_angvel)
    return rpy, rates, frames.heading_velocity(robot.pelvis_linvel, rpy[2])


def _command(command: jax.Array, dtype) -> jax.Array:
    """The command as a (3,) array of dtype: (vx, vy) m/s, yaw rate rad/s; any other shape is an error."""
    command = jnp.asarray(command, dtype)
    if command.shape != (3,):
        raise ValueError(f"controller: expected a command (vx, vy, yaw_rate) of shape (3,), got {command.shape}")
    return command


def _step_turn(cfg: ControllerConfig, q: jax.Array, stance: jax.Array, heading_d: jax.Array, yaw: jax.Array,
               yaw_rate: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A new step's turn delta () and its start posture (10,): the measured q less the turn offsets at tau = 0 on
    the hip yaws (module docstring)."""
    delta = regulators.turn_delta(heading_d, yaw, yaw_rate, cfg.step_time_s, cfg.heading_gain, cfg.turn_max_rad)
    start_stance, start_swing, _, _ = regulators.turn_offsets(delta, 0.0)
    q = jnp.asarray(q).at[symmetry.leg_motor_index(stance, symmetry.HIP_YAW)].add(-start_stance)
    return delta, q.at[symmetry.leg_motor_index(1 - stance, symmetry.HIP_YAW)].add(-start_swing)


def init_state(cfg: ControllerConfig, robot: RobotState, command: jax.Array) -> ControllerState:
    """The controller at the start of an episode: right stance, a step beginning at robot.time_s, the commanded
    heading 0 (the episode's start faces world +x).

    command (3,): desired (vx, vy) in the heading frame, m/s, and yaw rate, rad/s.
    """
    q, _ = _motor(robot)
    rpy, _, v = _orientation(robot)
    command = _command(command, v.dtype)
    zeros2 = jnp.zeros((2,), v.dtype)
    heading_d = jnp.zeros((), v.dtype)
    delta, q = _step_turn(cfg, q, jnp.asarray(symmetry.RIGHT, jnp.int32), heading_d, rpy[2], command[2])
    return ControllerState(
        stance=jnp.asarray(symmetry.RIGHT, jnp.int32),
        step_start_time_s=jnp.asarray(robot.time_s, v.dtype),
        step_start_q=q,
        step_mirror_q=q,
        step_count=jnp.asarray(0, jnp.int32),
        velocity_sum=zeros2,
        error_sum=zeros2,
        num_samples=jnp.asarray(0.0, v.dtype),
        avg_velocity=v,
        avg_error=v - command[:2],
        avg_velocity_prev=v,
        mid_velocity=v,
        mid_velocity_prev=v,
        mid_captured=jnp.asarray(False),
        foot_offset=zeros2,
        heading_d=heading_d,
        turn_delta=delta,
        params=decode(jnp.full((NUM_OUTPUTS,), 0.5, v.dtype), cfg),
    )


def observation(cfg: PolicyConfig, state: ControllerState, robot: RobotState, command: jax.Array,
                input_noise: jax.Array | None = None) -> jax.Array:
    """The policy's 12 inputs (policy.INPUT_NAMES order), normalised to [-0.5, 0.5] by cfg's ranges;
    mirrored in left stance with `cfg.mirror_observation`. command (3,) (vx, vy, yaw_rate); the yaw input is the
    heading error wrap(yaw - state.heading_d), the yaw-rate input the yaw rate less the commanded one (the
    mirror flips both, as it flips the commanded yaw rate). input_noise: (12,) added to the raw inputs (physical
    units) before the mirror, as a sensor's error (`task.noise`); None: none."""
    rpy, rates, _ = _orientation(robot)
    command = _command(command, rpy.dtype)
    yaw_error = frames.wrap_angle(rpy[2] - state.heading_d.astype(rpy.dtype))
    raw = jnp.concatenate([command[:2], state.avg_velocity, state.avg_error, rpy[:2], yaw_error[None], rates[:2],
                           (rates[2] - command[2])[None]])
    if input_noise is not None:
        raw = raw + jnp.asarray(input_noise, raw.dtype)
    if cfg.mirror_observation:  # left stance: what the mirrored robot, in right stance, would measure
        raw = jnp.where(state.stance == symmetry.LEFT, raw * jnp.asarray(policy_lib.MIRROR_SIGNS, raw.dtype), raw)
    return policy_lib.normalise(cfg, raw)


def phase(cfg: ControllerConfig, state: ControllerState, time_s: jax.Array) -> jax.Array:
    """Eq. (3): tau = (t - t^-) / t_step, clipped to [0, 1]."""
    return jnp.clip((time_s - state.step_start_time_s) / cfg.step_time_s, 0.0, 1.0)


def bezier_coefficients(state: ControllerState) -> jax.Array:
    """The step's Bezier coefficients (8, 6) in role coordinates: alpha[0] = step-start posture (Eq. 12),
    alpha[1..4] from the policy, alpha[5] by impact invariance (module docstring)."""
    start = symmetry.joints_to_role(state.step_start_q, state.stance)
    end = symmetry.swap_roles(symmetry.joints_to_role(state.step_mirror_q, state.stance))
    return jnp.concatenate([start[:, None], state.params.alpha_free.astype(start.dtype), end[:, None]], axis=1)


def _placement_joints(swing: jax.Array) -> jax.Array:
    """Motor indices (2,) of the swing hip pitch and roll, which the foot-placement offsets move."""
    return jnp.stack([symmetry.leg_motor_index(swing, symmetry.HIP_PITCH), symmetry.leg_motor_index(swing, symmetry.HIP_ROLL)])


def end_posture(state: ControllerState) -> jax.Array:
    """The step's desired end posture (10,) in motor joints: alpha[5] (the mirror image of step_mirror_q,
    module docstring) plus the foot-placement offsets (at full weight at tau = 1; none if v[k] was not
    taken yet). The feet, which have no curve, hold their mirrored values, which nothing reads."""
    offset = jnp.where(state.mid_captured, state.foot_offset, jnp.zeros_like(state.foot_offset))
    end = symmetry.mirror(state.step_mirror_q)
    return end.at[_placement_joints(1 - state.stance)].add(offset.astype(end.dtype))


_HIP_ROLLS = jnp.array([symmetry.leg_motor_index(side, symmetry.HIP_ROLL) for side in (symmetry.LEFT, symmetry.RIGHT)])


def _next_mirror_posture(cfg: ControllerConfig, state: ControllerState, q: jax.Array) -> jax.Array:
    """step_mirror_q of the step after a swap: measured q, or the nominal end posture (hip rolls leaked)."""
    if cfg.step_end_posture != "nominal":
        return q
    end = end_posture(state).astype(q.dtype)
    if not (cfg.width_leak or cfg.lean_leak):
        return end
    roll_left, roll_right = end[_HIP_ROLLS[0]], end[_HIP_ROLLS[1]]
    width, lean = 0.5 * (roll_left - roll_right), 0.5 * (roll_left + roll_right)  # the mirror keeps w, flips lean
    width, lean = (1.0 - cfg.width_leak) * width, (1.0 - cfg.lean_leak) * lean
    return end.at[_HIP_ROLLS].set(jnp.stack([lean + width, lean - width]))


def swap(cfg: ControllerConfig, state: ControllerState, robot: RobotState, yaw: jax.Array,
          yaw_rate: jax.Array) -> ControllerState:
    """The state right after the legs swap roles at robot.time_s (pelvis yaw, rad; commanded yaw rate, rad/s)."""
    q, _ = _motor(robot)
    n = jnp.maximum(state.num_samples, 1.0)
    has_samples = state.num_samples > 0
    delta, q = _step_turn(cfg, q, 1 - state.stance, state.heading_d, yaw, yaw_rate)
    return state.replace(
        stance=1 - state.stance,
        step_start_time_s=jnp.asarray(robot.time_s, state.step_start_time_s.dtype),
        step_start_q=q,
        step_mirror_q=_next_mirror_posture(cfg, state, q),
        turn_delta=delta.astype(state.turn_delta.dtype),
        step_count=state.step_count + 1,
        velocity_sum=jnp.zeros_like(state.velocity_sum),
        error_sum=jnp.zeros_like(state.error_sum),
        num_samples=jnp.zeros_like(state.num_samples),
        avg_velocity=jnp.where(has_samples, state.velocity_sum / n, state.avg_velocity),
        avg_velocity_prev=state.avg_velocity,
        avg_error=jnp.where(has_samples, state.error_sum / n, state.avg_error),
        mid_captured=jnp.asarray(False),
    )


def swap_due(cfg: ControllerConfig, state: ControllerState, robot: RobotState, dt: float) -> jax.Array:
    """() bool: the step is over at robot.time_s: tau reaches 1 (half a tick early), or with `touchdown_swap`
    the swing foot is below touchdown_height_m after mid-step."""
    t_step = cfg.step_time_s
    elapsed = robot.time_s - state.step_start_time_s
    swing = 1 - state.stance
    touchdown = (elapsed > 0.5 * t_step) & (robot.foot_pos[swing, 2] < cfg.touchdown_height_m)
    return (elapsed >= t_step - 0.5 * dt) | (cfg.touchdown_swap & touchdown)


def capture_mid_step(cfg: ControllerConfig, state: ControllerState, tau: jax.Array, kfp: jax.Array,
                     command: jax.Array) -> ControllerState:
    """At mid-step (tau = 0.5), once per step: v[k], v[k-1] and the foot-placement offsets, Eqs. (4, 5)."""
    capture = (tau >= 0.5) & ~state.mid_captured
    v_mid = state.velocity_sum / state.num_samples
    v_prev = jnp.where(state.step_count == 0, v_mid, state.mid_velocity)  # no step k-1 before the first
    v_change = v_mid - v_prev  # v[k] - v[k-1] of the derivative terms
    if cfg.lateral_derivative == "step_means":  # module docstring: the last two completed steps' means
        v_change = v_change.at[1].set(state.avg_velocity[1] - state.avg_velocity_prev[1])
    offset = regulators.foot_placement(kfp, v_mid, v_change, command)
    return state.replace(
        mid_velocity=jnp.where(capture, v_mid, state.mid_velocity),
        mid_velocity_prev=jnp.where(capture, v_prev, state.mid_velocity_prev),
        foot_offset=jnp.where(capture, offset, state.foot_offset),
        mid_captured=state.mid_captured | capture,
    )


def joint_targets(cfg: ControllerConfig, state: ControllerState, robot: RobotState, q: jax.Array, rpy: jax.Array,
                  rates: jax.Array, tau: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Eqs. (2, 4, 5, 8): (q_des, dq_des) (10,): the Bezier curves on the legs of this stance, the swing ankle
    level, the stance ankle held (its target is ignored: kp = kd = 0), the foot-placement offsets ramped in, the
    turn offsets on the hip yaws (module docstring)."""
    t_step = cfg.step_time_s
    stance, swing = state.stance, 1 - state.stance
    alpha = bezier_coefficients(state)
    role_q = bezier(alpha, tau)
    role_dq = bezier_derivative(alpha, tau) / t_step
    swing_leg = swing * _NUM_LEG_JOINTS
    foot_q, foot_dq = regulators.swing_ankle_target(
        rpy[1], rates[1], robot.joint_q[swing_leg + _CHAIN], robot.joint_dq[swing_leg + _CHAIN], cfg.ankle_offset_rad
    )
    stance_foot = symmetry.leg_motor_index(stance, symmetry.FOOT)
    feet_q = jnp.where(swing == symmetry.LEFT, jnp.stack([foot_q, q[stance_foot]]), jnp.stack([q[stance_foot], foot_q]))
    feet_dq = jnp.where(swing == symmetry.LEFT, jnp.stack([foot_dq, 0.0]), jnp.stack([0.0, foot_dq]))
    q_des = symmetry.role_to_joints(role_q, stance, feet_q)
    dq_des = symmetry.role_to_joints(role_dq, stance, feet_dq)
    weight, dweight_dtau = regulators.placement_ramp(tau, cfg.foot_placement_ramp)
    placement_joints = _placement_joints(swing)
    q_des = q_des.at[placement_joints].add(weight * state.foot_offset)
    dq_des = dq_des.at[placement_joints].add(dweight_dtau / t_step * state.foot_offset)
    yaw_joints = jnp.stack([symmetry.leg_motor_index(stance, symmetry.HIP_YAW), symmetry.leg_motor_index(swing, symmetry.HIP_YAW)])
    turn_stance, turn_swing, dturn_stance, dturn_swing = regulators.turn_offsets(state.turn_delta, tau)
    q_des = q_des.at[yaw_joints].add(jnp.stack([turn_stance, turn_swing]).astype(q_des.dtype))
    dq_des = dq_des.at[yaw_joints].add((jnp.stack([dturn_stance, dturn_swing]) / t_step).astype(dq_des.dtype))
    return q_des, dq_des


def gains(cfg: ControllerConfig, stance: jax.Array, params: ControllerParams, q: jax.Array, rpy: jax.Array,
          rates: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Eqs. (6, 7) and the PD gains: (kp, kd, tau_ff) (10,), the stance ankle passive, the torso torques on the
    stance hip roll and pitch."""
    torso = regulators.torso_torques(params.kt, rpy, rates)
    torso_joints = jnp.stack(
        [symmetry.leg_motor_index(stance, symmetry.HIP_ROLL), symmetry.leg_motor_index(stance, symmetry.HIP_PITCH)]
    )
    tau_ff = jnp.zeros_like(q).at[torso_joints].set(torso)
    stance_foot = symmetry.leg_motor_index(stance, symmetry.FOOT)
    kp = jnp.tile(jnp.asarray(cfg.kp, q.dtype), 2).at[stance_foot].set(0.0)
    kd = jnp.tile(params.kd.astype(q.dtype), 2).at[stance_foot].set(0.0)
    return kp, kd, tau_ff


def tick(
    cfg: ControllerConfig,
    policy: policy_lib.Policy,
    theta: jax.Array,
    state: ControllerState,
    robot: RobotState,
    command: jax.Array,
    dt: float,
    input_noise: jax.Array | None = None,
) -> tuple[ControllerState, PDTargets]:
    """Advances the controller to robot.time_s and returns the PD targets until the next tick.

    cfg and policy are static (close over them when jitting); theta (num_params,) the policy's flat
    parameters; command (3,) desired (vx, vy) in the heading frame, m/s, and yaw rate, rad/s; dt the tick period, s; input_noise
    (12,) or None: the policy inputs' observation noise (`observation`); the regulators read the true state.
    """
    q, dq = _motor(robot)
    rpy, rates, velocity = _orientation(robot)
    command = _command(command, velocity.dtype)
    v_des, yaw_rate = command[:2], command[2]

    # 0. The commanded heading.
    state = state.replace(heading_d=state.heading_d + yaw_rate * dt)
    # 1. Swap legs when the step is over.
    due = swap_due(cfg, state, robot, dt)
    swapped = swap(cfg, state, robot, rpy[2], yaw_rate)
    state = jax.tree.map(lambda a, b: jnp.where(due, a, b), swapped, state)
    tau = phase(cfg, state, robot.time_s)
    state = state.replace(
        velocity_sum=state.velocity_sum + velocity,
        error_sum=state.error_sum + (velocity - v_des),
        num_samples=state.num_samples + 1.0,
    )
    # 2. The policy, every tick.
    outputs = policy.apply(theta, observation(policy.cfg, state, robot, command, input_noise))
    params = decode(outputs, cfg)
    state = state.replace(params=params)
    # 3. Mid-step velocity v[k] and the foot-placement offsets, Eqs. (4, 5).
    state = capture_mid_step(cfg, state, tau, params.kfp, v_des)
    # 4. Targets: Bezier virtual constraints (Eq. 2) in role coordinates, the ankles, foot placement, torso.
    q_des, dq_des = joint_targets(cfg, state, robot, q, rpy, rates, tau)
    kp, kd, tau_ff = gains(cfg, state.stance, params, q, rpy, rates)
    return state, PDTargets(q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau_ff)


def make_tick_fn(cfg: ControllerConfig, policy: policy_lib.Policy, dt: float) -> Any:
    """tick with cfg, policy and dt bound: (theta, state, robot, command) -> (state, PDTargets)."""

    def tick_fn(theta: jax.Array, state: ControllerState, robot: RobotState, command: jax.Array):
        return tick(cfg, policy, theta, state, robot, command, dt)

    return tick_fn
