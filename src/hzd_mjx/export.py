"""The policy and one controller tick in plain NumPy and Python floats, for one robot, without JAX.

A drop-in for `policy.Policy.apply` and `hzd.controller.tick` on a real-time control computer (or any
process that should not carry XLA): the same equations in the same order, in float64, on the same
structs (`ControllerState`, `RobotState`, `PDTargets`) holding NumPy arrays and Python numbers.
tests/test_export.py checks it against the JAX version on random states and parameters.

    controller = export.make_controller(config, theta)      # theta: the policy's flat (5069,) vector
    state = controller.init_state(robot, command)
    state, targets = controller.tick(state, robot, command)  # once per control tick

Scalars are Python floats and the small vectors NumPy arrays: at this size NumPy's per-call overhead,
not arithmetic, is the cost, so the code keeps the number of NumPy calls low (about 40 per tick).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.config import Config, ControllerConfig, PolicyConfig
from hzd_mjx.hzd import symmetry
from hzd_mjx.hzd.bezier import DEGREE
from hzd_mjx.hzd.controller import ControllerState
from hzd_mjx.hzd.params import NUM_ALPHA_OUTPUTS, NUM_FREE_COEFFS, NUM_KD, NUM_KFP, NUM_OUTPUTS, ControllerParams, output_bounds
from hzd_mjx.hzd.regulators import PLACEMENT_PITCH_SIGN, PLACEMENT_ROLL_SIGN, TORSO_PITCH_SIGN, TORSO_ROLL_SIGN
from hzd_mjx.types import PDTargets, RobotState

_MOTORS = np.array(symmetry.MOTOR_IN_JOINTS)
_L = symmetry.NUM_LEG_MOTORS
_HIP_ROLLS = np.array([symmetry.LEFT * _L + symmetry.HIP_ROLL, symmetry.RIGHT * _L + symmetry.HIP_ROLL])
_NUM_LEG_JOINTS = len(symmetry.LEG_JOINTS)
_CHAIN = np.array([symmetry.LEG_JOINTS.index(j) for j in ("hip-pitch", "knee", "shin", "tarsus")])
_FLIP = symmetry.MIRROR_SIGNS[:4]  # role-coordinate signs under the mirror (hip roll, yaw flip)
_BINOM = [np.array([math.comb(m, k) for k in range(m + 1)], float) for m in range(DEGREE + 1)]
# joints_to_role as a gather: role = sign * q[index], per stance side (module `hzd.symmetry`).
_ROLE_INDEX = {symmetry.RIGHT: np.r_[_L:_L + 4, 0:4], symmetry.LEFT: np.r_[0:4, _L:_L + 4]}
_ROLE_SIGN = {symmetry.RIGHT: np.ones(8), symmetry.LEFT: np.r_[_FLIP, _FLIP]}
# role_to_joints as a scatter: q[index] = sign * role, per stance side; the feet are set separately.
_JOINT_INDEX = {symmetry.RIGHT: np.r_[_L:_L + 4, 0:4], symmetry.LEFT: np.r_[0:4, _L:_L + 4]}
# swap_roles as a gather on role coordinates: [st, sw] -> [F sw, F st].
_SWAP_INDEX, _SWAP_SIGN = np.r_[4:8, 0:4], np.r_[_FLIP, _FLIP]
# symmetry.mirror (T q) as a gather on motor joints: swap the legs, flip hip roll and yaw.
_MIRROR_INDEX, _MIRROR_SIGN = np.r_[_L:2 * _L, 0:_L], np.tile(symmetry.MIRROR_SIGNS, 2)


# ---------------------------------------------------------------------------------------------
# The policy network.


@dataclasses.dataclass(frozen=True)
class MLP:
    """`policy.MLP` in NumPy: dense ReLU layers, sigmoid output, float64 weights."""

    kernels: tuple[np.ndarray, ...]  # (n_in, n_out) each
    biases: tuple[np.ndarray, ...]  # (n_out,) each

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Normalised inputs (12,) -> outputs (45,) in (0, 1)."""
        last = len(self.kernels) - 1
        for i, (kernel, bias) in enumerate(zip(self.kernels, self.biases)):
            x = x @ kernel + bias
            x = np.maximum(x, 0.0) if i < last else 1.0 / (1.0 + np.exp(-x))
        return x


def make_mlp(policy: policy_lib.Policy, theta: np.ndarray) -> MLP:
    """The network with flat parameters theta (num_params,) (the layout of `policy.unravel`)."""
    theta = np.asarray(theta)
    if theta.shape != (policy.num_params,):
        raise ValueError(f"export: expected theta of shape ({policy.num_params},), got {theta.shape}")
    layers = policy_lib.dense_layers(policy.unravel(theta))
    as64 = lambda x: np.ascontiguousarray(np.asarray(x, np.float64))  # noqa: E731
    return MLP(tuple(as64(layer["kernel"]) for layer in layers), tuple(as64(layer["bias"]) for layer in layers))


# ---------------------------------------------------------------------------------------------
# Frames (`hzd.frames`) on Python floats.


def _rpy(quat: np.ndarray) -> tuple[float, float, float]:
    w, x, y, z = np.asarray(quat).tolist()
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _rates(roll: float, pitch: float, angvel: np.ndarray) -> tuple[float, float, float]:
    wx, wy, wz = np.asarray(angvel).tolist()
    cos_pitch = max(math.cos(pitch), 0.05)
    s = wy * math.sin(roll) + wz * math.cos(roll)
    return wx + s * math.sin(pitch) / cos_pitch, wy * math.cos(roll) - wz * math.sin(roll), s / cos_pitch


def _heading_velocity(linvel: np.ndarray, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    vx, vy = np.asarray(linvel)[:2].tolist()
    return c * vx + s * vy, -s * vx + c * vy


def _bernstein(degree: int, tau: float) -> np.ndarray:
    """b_k(tau), k = 0..degree (0**0 = 1, as jnp.power)."""
    return _BINOM[degree] * np.array([tau**k * (1.0 - tau) ** (degree - k) for k in range(degree + 1)])


# ---------------------------------------------------------------------------------------------
# The controller.


@dataclasses.dataclass(frozen=True)
class Controller:
    """`hzd.controller` for one robot with fixed policy parameters. Build with `make_controller`."""

    cfg: ControllerConfig
    policy_cfg: PolicyConfig
    mlp: MLP
    dt: float  # control tick, s
    input_low: np.ndarray  # (12,)
    input_range: np.ndarray  # (12,) high - low
    output_low: np.ndarray  # (45,)
    output_range: np.ndarray  # (45,)
    kp: np.ndarray  # (10,) cfg.kp on both legs

    def decode(self, outputs: np.ndarray) -> ControllerParams:
        """`hzd.params.decode`: outputs (45,) in (0, 1) -> ControllerParams."""
        values = self.output_low + outputs * self.output_range
        a, b, c = NUM_ALPHA_OUTPUTS, NUM_ALPHA_OUTPUTS + NUM_KD, NUM_ALPHA_OUTPUTS + NUM_KD + NUM_KFP
        return ControllerParams(alpha_free=values[:a].reshape(symmetry.NUM_ROLE, NUM_FREE_COEFFS), kd=values[a:b],
                                kfp=values[b:c], kt=values[c:])

    def init_state(self, robot: RobotState, command) -> ControllerState:
        """`hzd.controller.init_state`: right stance, a step beginning at robot.time_s."""
        roll, pitch, yaw = _rpy(robot.pelvis_quat)
        velocity = np.array(_heading_velocity(robot.pelvis_linvel, yaw))
        command = np.asarray(command, np.float64)
        q = np.asarray(robot.joint_q, np.float64)[_MOTORS]
        return ControllerState(
            stance=symmetry.RIGHT, step_start_time_s=float(robot.time_s),
            step_start_q=q, step_mirror_q=q, step_count=0,
            velocity_sum=np.zeros(2), error_sum=np.zeros(2), num_samples=0.0,
            avg_velocity=velocity, avg_error=velocity - command, avg_velocity_prev=velocity,
            mid_velocity=velocity, mid_velocity_prev=velocity,
            mid_captured=False, foot_offset=np.zeros(2), params=self.decode(np.full(NUM_OUTPUTS, 0.5)),
        )

    @staticmethod
    def _alpha(stance: int, start_q: np.ndarray, mirror_q: np.ndarray, alpha_free: np.ndarray) -> np.ndarray:
        """`hzd.controller.bezier_coefficients`: (8, 6) in role coordinates."""
        alpha = np.empty((symmetry.NUM_ROLE, DEGREE + 1))
        alpha[:, 0] = _ROLE_SIGN[stance] * start_q[_ROLE_INDEX[stance]]
        alpha[:, 1:DEGREE] = alpha_free
        alpha[:, DEGREE] = _SWAP_SIGN * (_ROLE_SIGN[stance] * mirror_q[_ROLE_INDEX[stance]])[_SWAP_INDEX]
        return alpha

    @staticmethod
    def _end_posture(stance: int, mirror_q: np.ndarray, foot_offset: np.ndarray) -> np.ndarray:
        """`hzd.controller.end_posture`: the mirror image of mirror_q plus the swing hip offsets (10,)."""
        end = _MIRROR_SIGN * mirror_q[_MIRROR_INDEX]
        swing = 1 - stance
        end[swing * _L + symmetry.HIP_PITCH] += foot_offset[0]
        end[swing * _L + symmetry.HIP_ROLL] += foot_offset[1]
        return end

    def tick(self, state: ControllerState, robot: RobotState, command) -> tuple[ControllerState, PDTargets]:
        """`hzd.controller.tick`: advances the controller to robot.time_s; returns the PD targets (float64)."""
        cfg, t_step, dt = self.cfg, self.cfg.step_time_s, self.dt
        time_s = float(robot.time_s)
        joint_q = np.asarray(robot.joint_q, np.float64)
        joint_dq = np.asarray(robot.joint_dq, np.float64)
        q = joint_q[_MOTORS]
        roll, pitch, yaw = _rpy(robot.pelvis_quat)
        roll_rate, pitch_rate, yaw_rate = _rates(roll, pitch, robot.pelvis_angvel)
        vx, vy = _heading_velocity(robot.pelvis_linvel, yaw)
        cx, cy = float(command[0]), float(command[1])

        # 1. Swap legs when the step is over.
        stance, step_start_time_s, step_start_q = int(state.stance), float(state.step_start_time_s), state.step_start_q
        step_mirror_q = state.step_mirror_q
        step_count, num_samples = int(state.step_count), float(state.num_samples)
        velocity_sum, error_sum = state.velocity_sum, state.error_sum
        avg_velocity, avg_error, mid_captured = state.avg_velocity, state.avg_error, bool(state.mid_captured)
        avg_velocity_prev = state.avg_velocity_prev
        elapsed = time_s - step_start_time_s
        touchdown = elapsed > 0.5 * t_step and float(robot.foot_pos[1 - stance][2]) < cfg.touchdown_height_m
        if elapsed >= t_step - 0.5 * dt or (cfg.touchdown_swap and touchdown):
            avg_velocity_prev = avg_velocity
            if num_samples > 0:
                avg_velocity, avg_error = velocity_sum / num_samples, error_sum / num_samples
            if cfg.step_end_posture == "nominal":
                step_mirror_q = self._end_posture(stance, step_mirror_q, state.foot_offset if mid_captured else np.zeros(2))
                if cfg.width_leak or cfg.lean_leak:  # `hzd.controller._next_mirror_posture`
                    roll_left, roll_right = step_mirror_q[_HIP_ROLLS]
                    width = (1.0 - cfg.width_leak) * 0.5 * (roll_left - roll_right)
                    lean = (1.0 - cfg.lean_leak) * 0.5 * (roll_left + roll_right)
                    step_mirror_q[_HIP_ROLLS] = lean + width, lean - width
            else:
                step_mirror_q = q
            stance, step_start_time_s, step_start_q = 1 - stance, time_s, q
            step_count, num_samples, mid_captured = step_count + 1, 0.0, False
            velocity_sum, error_sum = np.zeros(2), np.zeros(2)
        swing = 1 - stance
        tau = min(max((time_s - step_start_time_s) / t_step, 0.0), 1.0)
        velocity_sum = velocity_sum + (vx, vy)
        error_sum = error_sum + (vx - cx, vy - cy)
        num_samples += 1.0

        # 2. The policy.
        raw = np.array([cx, cy, avg_velocity[0], avg_velocity[1], avg_error[0], avg_error[1], roll, pitch, yaw,
                        roll_rate, pitch_rate, yaw_rate])
        if self.policy_cfg.mirror_observation and stance == symmetry.LEFT:
            raw = raw * policy_lib.MIRROR_SIGNS
        obs = np.minimum(np.maximum((raw - self.input_low) / self.input_range - 0.5, -0.5), 0.5)
        params = self.decode(self.mlp(obs))

        # 3. Mid-step velocity v[k] and the foot-placement offsets, Eqs. (4, 5).
        mid_velocity, mid_velocity_prev, foot_offset = state.mid_velocity, state.mid_velocity_prev, state.foot_offset
        if tau >= 0.5 and not mid_captured:
            v_mid = velocity_sum / num_samples
            v_prev = v_mid if step_count == 0 else mid_velocity
            kpx, kdx, kpy, kdy = (float(k) for k in params.kfp)
            lateral_change = (float(avg_velocity[1] - avg_velocity_prev[1]) if cfg.lateral_derivative == "step_means"
                              else v_mid[1] - v_prev[1])  # the last two completed steps' means, or mid-steps
            delta_pitch = kpx * (v_mid[0] - cx) + kdx * (v_mid[0] - v_prev[0])
            delta_roll = kpy * (v_mid[1] - cy) + kdy * lateral_change
            mid_velocity, mid_velocity_prev = v_mid, v_prev
            foot_offset = np.array([PLACEMENT_PITCH_SIGN * delta_pitch, PLACEMENT_ROLL_SIGN * delta_roll])
            mid_captured = True

        # 4. Bezier targets, Eq. (2), in role coordinates; impact invariance for alpha[5].
        alpha = self._alpha(stance, step_start_q, step_mirror_q, params.alpha_free)
        role_q = alpha @ _bernstein(DEGREE, tau)
        role_dq = (DEGREE * (alpha[:, 1:] - alpha[:, :-1])) @ _bernstein(DEGREE - 1, tau) / t_step
        # Eq. (8): swing ankle level; the stance ankle passive.
        chain = swing * _NUM_LEG_JOINTS + _CHAIN
        foot_q = pitch - float(joint_q[chain].sum()) + cfg.ankle_offset_rad
        foot_dq = pitch_rate - float(joint_dq[chain].sum())
        stance_foot, swing_foot = stance * _L + symmetry.FOOT, swing * _L + symmetry.FOOT
        q_des, dq_des = np.empty(10), np.empty(10)
        index, sign = _JOINT_INDEX[stance], _ROLE_SIGN[stance]
        q_des[index], dq_des[index] = sign * role_q, sign * role_dq
        q_des[swing_foot], q_des[stance_foot] = foot_q, q[stance_foot]
        dq_des[swing_foot], dq_des[stance_foot] = foot_dq, 0.0

        # Eqs. (4, 5): foot-placement offsets on the swing hip pitch and roll, ramped in after mid-step.
        s = min(max((tau - 0.5) / cfg.foot_placement_ramp, 0.0), 1.0)
        weight, dweight_dtau = s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / cfg.foot_placement_ramp
        pitch_joint, roll_joint = swing * _L + symmetry.HIP_PITCH, swing * _L + symmetry.HIP_ROLL
        q_des[pitch_joint] += weight * foot_offset[0]
        q_des[roll_joint] += weight * foot_offset[1]
        dq_des[pitch_joint] += dweight_dtau / t_step * foot_offset[0]
        dq_des[roll_joint] += dweight_dtau / t_step * foot_offset[1]

        # Eqs. (6, 7): torso regulation, feed-forward on the stance hip roll and pitch.
        kt = params.kt
        tau_ff = np.zeros(10)
        tau_ff[stance * _L + symmetry.HIP_ROLL] = TORSO_ROLL_SIGN * (kt[0] * roll + kt[1] * roll_rate)
        tau_ff[stance * _L + symmetry.HIP_PITCH] = TORSO_PITCH_SIGN * (kt[2] * pitch + kt[3] * pitch_rate)

        kp = self.kp.copy()
        kd = np.concatenate([params.kd, params.kd])
        kp[stance_foot] = kd[stance_foot] = 0.0
        new_state = ControllerState(
            stance=stance, step_start_time_s=step_start_time_s, step_start_q=step_start_q, step_mirror_q=step_mirror_q,
            step_count=step_count,
            velocity_sum=velocity_sum, error_sum=error_sum, num_samples=num_samples, avg_velocity=avg_velocity,
            avg_error=avg_error, avg_velocity_prev=avg_velocity_prev, mid_velocity=mid_velocity, mid_velocity_prev=mid_velocity_prev,
            mid_captured=mid_captured, foot_offset=foot_offset, params=params,
        )
        return new_state, PDTargets(q_des=q_des, dq_des=dq_des, kp=kp, kd=kd, tau_ff=tau_ff)


def make_controller(config: Config, theta: np.ndarray) -> Controller:
    """The NumPy controller of `config` (controller, policy, env.control_dt_s) with policy parameters theta."""
    policy = policy_lib.make_policy(config.policy)
    low, high = policy_lib.input_ranges(config.policy)
    out_low, out_high = output_bounds(config.controller)
    return Controller(
        cfg=config.controller, policy_cfg=config.policy, mlp=make_mlp(policy, theta), dt=float(config.env.control_dt_s),
        input_low=low, input_range=high - low, output_low=out_low, output_range=out_high - out_low,
        kp=np.tile(np.asarray(config.controller.kp, np.float64), 2),
    )
