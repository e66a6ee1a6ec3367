"""Turning (a yaw-rate command): the heading error and the step's turn (`hzd.regulators.turn_delta`,
`turn_offsets`), their sign on the MuJoCo model, and what the controller does with them (`hzd.controller`).
The kernel twin is compared in tests/test_kernel_parity.py, test_export.py and test_native_kernel.py."""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.config import ControllerConfig, PolicyConfig
from hzd_mjx.hzd import controller, frames, pd, policy as policy_lib, regulators, symmetry
from hzd_mjx.robot import cassie, names
from hzd_mjx.types import PDTargets, RobotState

DT = 0.001
MOTORS = list(names.MOTOR_IN_JOINTS)
STANDING_Q14 = np.array([cassie.STANDING_JOINTS[f"{side}-{j}"] for side in names.SIDES for j in names.LEG_JOINTS],
                        np.float32)


def _yaw_quat(yaw: float) -> jnp.ndarray:
    return jnp.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], jnp.float32)


def _robot(time_s: float, yaw: float = 0.0, yaw_rate: float = 0.0, joint_q=STANDING_Q14) -> RobotState:
    return RobotState(
        time_s=jnp.float32(time_s), pelvis_pos=jnp.array([0.0, 0.0, 1.0]), pelvis_quat=_yaw_quat(yaw),
        pelvis_linvel=jnp.zeros(3), pelvis_angvel=jnp.array([0.0, 0.0, yaw_rate]),
        joint_q=jnp.asarray(joint_q, jnp.float32), joint_dq=jnp.zeros(14),
        foot_pos=jnp.array([[0.0, 0.135, 0.0], [0.0, -0.135, 0.0]]), com_pos=jnp.zeros(3))


def _yaw_joints(stance: int) -> list[int]:
    return [int(symmetry.leg_motor_index(stance, symmetry.HIP_YAW)), int(symmetry.leg_motor_index(1 - stance, symmetry.HIP_YAW))]


def test_wrap_angle_and_the_steps_turn_worked_values():
    np.testing.assert_allclose(frames.wrap_angle(jnp.array([0.0, 0.3, -3.0, np.pi, -np.pi, 6.0, -7.0, 4 * np.pi + 0.1])),
                               [0.0, 0.3, -3.0, np.pi, np.pi, 6.0 - 2 * np.pi, -7.0 + 2 * np.pi, 0.1], atol=1e-5)
    assert float(frames.wrap_angle(jnp.float32(0.25))) == np.float32(0.25)  # exact inside (-pi, pi)
    # Feed-forward: the commanded yaw over the step; feedback: a fraction of the heading error at its end.
    assert float(regulators.turn_delta(0.0, 0.0, 0.4, 0.35, 0.0, 0.3)) == pytest.approx(0.14)
    assert float(regulators.turn_delta(0.0, 0.1, 0.0, 0.35, 0.5, 0.3)) == pytest.approx(-0.05)  # turn back
    assert float(regulators.turn_delta(2 * np.pi, 0.1, 0.0, 0.35, 0.5, 0.3)) == pytest.approx(-0.05, abs=1e-6)  # wrapped
    assert float(regulators.turn_delta(0.0, 0.0, 2.0, 0.35, 0.5, 0.3)) == pytest.approx(0.3)  # clipped
    assert float(regulators.turn_delta(0.0, 0.0, -2.0, 0.35, 0.0, 0.3)) == pytest.approx(-0.3)
    # Offsets: the stance hip yaw falls by delta, the swing one rises; continuous across a swap.
    stance0, swing0, dstance, dswing = regulators.turn_offsets(0.2, 0.0)
    stance1, swing1, _, _ = regulators.turn_offsets(0.2, 1.0)
    assert (stance0, stance1, swing0, swing1, dstance, dswing) == pytest.approx((0.1, -0.1, -0.1, 0.1, -0.2, 0.2))
    assert regulators.turn_offsets(0.2, 0.0)[0] == pytest.approx(swing1)  # the new stance starts where the swing ended


@pytest.fixture(scope="module")
def model():
    return cassie.make_model("feet")


def _turn_on_one_foot(model, stance: int, delta: float, duration_s: float = 0.25) -> tuple[float, float]:
    """The robot on its stance foot only (the swing foot's collisions off), a PD hold of the standing posture
    plus the turn offsets of delta over duration_s: the pelvis yaw and the swing foot's yaw after, rad.

    The model's blade touches the floor at one point here, where a point contact has no torsional friction
    and the blade would spin under the hip-yaw torque; the stance blade gets the torsional friction of a foot
    of its length (condim 4, 0.1 m), as two contacts along it would give."""
    one_foot = copy.deepcopy(model)
    swing_body = one_foot.body(f"{names.SIDES[1 - stance]}-foot").id
    stance_geoms = one_foot.geom_bodyid == one_foot.body(f"{names.SIDES[stance]}-foot").id
    one_foot.geom_contype[one_foot.geom_bodyid == swing_body] = 0
    one_foot.geom_condim[stance_geoms] = 4
    one_foot.geom_friction[stance_geoms, 1] = 0.1
    data = mujoco.MjData(one_foot)
    mujoco.mj_resetDataKeyframe(one_foot, data, one_foot.key(names.STANDING_KEYFRAME).id)
    mujoco.mj_forward(one_foot, data)
    layout = names.make_layout(one_foot)
    q_hold = data.qpos[layout.joint_qpos][MOTORS].copy()
    yaws = _yaw_joints(stance)
    while data.time < duration_s:
        tau = data.time / duration_s
        offsets = regulators.turn_offsets(delta, tau)
        q_des, dq_des = q_hold.copy(), np.zeros(10)
        q_des[yaws] += [float(offsets[0]), float(offsets[1])]
        dq_des[yaws] += [float(offsets[2]) / duration_s, float(offsets[3]) / duration_s]
        targets = PDTargets(q_des=q_des, dq_des=dq_des, kp=np.tile([400.0, 400, 400, 400, 100], 2),
                            kd=np.tile([10.0, 10, 10, 10, 2], 2), tau_ff=np.zeros(10))
        q, dq = data.qpos[layout.joint_qpos][MOTORS], data.qvel[layout.joint_qvel][MOTORS]
        data.ctrl[layout.motor_actuator] = np.asarray(pd.pd_torque(targets, q, dq, layout.motor_torque_limit)) / layout.motor_gear
        mujoco.mj_step(one_foot, data)
    foot = data.xquat[swing_body]
    foot_yaw = float(frames.quat_to_rpy(jnp.asarray(foot))[2])
    return float(frames.quat_to_rpy(jnp.asarray(data.qpos[3:7]))[2]), foot_yaw


def test_a_positive_turn_yaws_the_pelvis_counter_clockwise_on_its_stance_foot(model):
    """The turn offsets on a robot standing on one foot: a positive delta yaws the pelvis +z (counter-clockwise
    seen from above) by a good part of delta within the step, and the swing foot further, against the same hold
    without a turn; a negative delta the other way; either stance."""
    for stance in (symmetry.LEFT, symmetry.RIGHT):
        base_pelvis, base_foot = _turn_on_one_foot(model, stance, 0.0)
        for delta in (0.2, -0.2):
            pelvis, foot = _turn_on_one_foot(model, stance, delta)
            turned, foot_turned = (float(frames.wrap_angle(jnp.float32(x - base)))
                                   for x, base in ((pelvis, base_pelvis), (foot, base_foot)))
            assert np.sign(turned) == np.sign(delta), (stance, delta, turned)
            assert 0.3 * abs(delta) < abs(turned) < 1.2 * abs(delta), (stance, delta, turned)
            assert np.sign(foot_turned) == np.sign(delta) and abs(foot_turned) > abs(turned), (stance, delta, foot_turned)


@pytest.fixture(scope="module")
def ticks():
    """Jitted ticks: feed-forward only, and with heading feedback, the Bezier coefficients fixed."""
    policy = policy_lib.make_policy(PolicyConfig())
    fixed = ControllerConfig(alpha_bounds_rad=((0.0, 0.0), (0.0, 0.0), (0.5, 0.5), (-1.2, -1.2), (0.1, 0.1), (0.0, 0.0),
                                               (0.7, 0.7), (-1.5, -1.5)))
    feedback = dataclasses.replace(fixed, heading_gain=0.5)
    theta = policy.init(jax.random.key(0))
    return {name: (cfg, jax.jit(controller.make_tick_fn(cfg, policy, DT))) for name, cfg in
            (("feed_forward", fixed), ("feedback", feedback))}, theta


def test_the_first_step_turns_by_the_commanded_yaw_and_starts_at_the_measured_posture(ticks):
    """init_state: heading 0, the first step's turn yaw_rate * step_time_s; the targets at tau = 0 are the measured
    hip yaws (the offsets are not counted twice); heading_d integrates the yaw rate; the turn is fixed over the
    step and the offsets move the stance hip yaw by -delta, the swing one by +delta over it."""
    fns, theta = ticks
    cfg, tick = fns["feed_forward"]
    command = jnp.array([0.0, 0.0, 0.4])
    q14 = STANDING_Q14 + np.float32(0.03) * np.sin(np.arange(14)).astype(np.float32)
    state = controller.init_state(cfg, _robot(0.0, joint_q=q14), command)
    delta = 0.4 * cfg.step_time_s
    assert float(state.heading_d) == 0.0 and float(state.turn_delta) == pytest.approx(delta)
    state, first = tick(theta, state, _robot(0.0, joint_q=q14), command)
    yaws = _yaw_joints(symmetry.RIGHT)
    np.testing.assert_allclose(np.asarray(first.q_des)[yaws], q14[MOTORS][yaws], atol=1e-6)
    assert float(state.heading_d) == pytest.approx(0.4 * DT)
    no_turn = controller.init_state(cfg, _robot(0.0, joint_q=q14), jnp.zeros(3))
    for k in range(1, 340):
        state, targets = tick(theta, state, _robot(k * DT, joint_q=q14), command)
        no_turn, straight = tick(theta, no_turn, _robot(k * DT, joint_q=q14), jnp.zeros(3))
    assert int(state.step_count) == 0 and float(state.turn_delta) == pytest.approx(delta)
    assert float(state.heading_d) == pytest.approx(0.4 * 340 * DT, rel=1e-4)
    tau = 339 * DT / cfg.step_time_s
    turn = np.asarray(targets.q_des)[yaws] - np.asarray(straight.q_des)[yaws]
    # The turning step's curves start and (impact invariance of that start) end delta/2 lower on the stance hip yaw
    # and higher on the swing one; the offsets add delta (1/2 - tau) and delta (tau - 1/2).
    ends = (1.0 - tau) ** 5 + tau**5  # the weights of alpha[0] and alpha[5] at tau
    np.testing.assert_allclose(turn, [delta * (0.5 - tau) - 0.5 * delta * ends, delta * (tau - 0.5) + 0.5 * delta * ends],
                               atol=1e-4)
    assert turn[0] < -0.8 * delta and turn[1] > 0.8 * delta  # near the step's end: the stance hip yaw down by about delta


def test_heading_feedback_turns_back_to_the_commanded_heading(ticks):
    """With heading_gain, a robot yawed away from the commanded heading turns back at the next swap, wrapped; the
    policy's yaw input is the heading error and its yaw-rate input the rate error."""
    fns, theta = ticks
    cfg, tick = fns["feedback"]
    state = controller.init_state(cfg, _robot(0.0, yaw=0.2), jnp.zeros(3))
    assert float(state.turn_delta) == pytest.approx(-0.5 * 0.2, rel=1e-5)
    state = controller.init_state(cfg, _robot(0.0, yaw=3.0), jnp.zeros(3)).replace(heading_d=jnp.float32(-3.0))
    for k in range(0, 352):
        state, _ = tick(theta, state, _robot(k * DT, yaw=3.0), jnp.zeros(3))
    assert int(state.step_count) == 1  # swapped: the new step turns by half the wrapped error (-3 - 3 + 2 pi)
    assert float(state.turn_delta) == pytest.approx(0.5 * (2 * np.pi - 6.0), rel=1e-4)
    robot = _robot(0.5, yaw=3.0, yaw_rate=0.7)
    obs = controller.observation(PolicyConfig(), state, robot, jnp.array([0.0, 0.0, 0.3]))
    low, high = policy_lib.input_ranges(PolicyConfig())
    raw = (np.asarray(obs) + 0.5) * (high - low) + low
    names_ = policy_lib.INPUT_NAMES
    assert raw[names_.index("yaw")] == pytest.approx(6.0 - 2 * np.pi, abs=1e-5)
    assert raw[names_.index("yaw_rate")] == pytest.approx(0.7 - 0.3, abs=1e-5)


def test_a_command_must_hold_a_yaw_rate():
    with pytest.raises(ValueError, match=r"vx, vy, yaw_rate\) of shape \(3,\)"):
        controller.init_state(ControllerConfig(), _robot(0.0), jnp.zeros(2))


def test_the_turning_options_are_checked():
    with pytest.raises(config_lib.ConfigError, match=r"^config: controller.heading_gain: must be >= 0"):
        config_lib.from_dict({"controller": {"heading_gain": -0.1}})
    with pytest.raises(config_lib.ConfigError, match=r"^config: controller.turn_max_rad: must be > 0"):
        config_lib.from_dict({"controller": {"turn_max_rad": 0.0}})
