"""The controller: frames, regulators' signs (checked with MuJoCo), phase and leg swaps, impact
invariance, jit/vmap smoke test, and a short closed-loop run in native MuJoCo."""

import dataclasses
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.config import ControllerConfig, PolicyConfig
from hzd_mjx.hzd import controller, frames, pd, regulators, symmetry
from hzd_mjx.hzd.bezier import bezier
from hzd_mjx.robot import cassie, names
from hzd_mjx.types import PDTargets, RobotState

DT = 0.001  # control tick, s
MOTORS = list(names.MOTOR_IN_JOINTS)


@pytest.fixture(scope="module")
def model():
    return cassie.make_model("feet")


@pytest.fixture(scope="module")
def layout(model):
    return names.make_layout(model)


@pytest.fixture(scope="module")
def policy():
    return policy_lib.make_policy(PolicyConfig())


@pytest.fixture(scope="module")
def theta(policy):
    return policy.init(jax.random.key(0))


def robot_state(model, data, layout) -> RobotState:
    """RobotState of one MjData (after mj_forward or mj_step)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return RobotState(
        time_s=f32(data.time), pelvis_pos=f32(data.qpos[0:3]), pelvis_quat=f32(data.qpos[3:7]),
        pelvis_linvel=f32(data.qvel[0:3]), pelvis_angvel=f32(data.qvel[3:6]),
        joint_q=f32(data.qpos[layout.joint_qpos]), joint_dq=f32(data.qvel[layout.joint_qvel]),
        foot_pos=f32(data.site_xpos[layout.foot_sites]), com_pos=f32(data.subtree_com[layout.pelvis_body]),
    )


def _quat_from_rpy(roll, pitch, yaw):
    """q = qz(yaw) qy(pitch) qx(roll), (w, x, y, z)."""
    def axis_quat(axis, angle):
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, np.eye(3)[axis], angle)
        return quat

    zy, out = np.zeros(4), np.zeros(4)
    mujoco.mju_mulQuat(zy, axis_quat(2, yaw), axis_quat(1, pitch))
    mujoco.mju_mulQuat(out, zy, axis_quat(0, roll))
    return out


STANDING_Q14 = np.array([
    v for side in names.SIDES for v in (
        cassie.STANDING_JOINTS[f"{side}-{j}"] for j in names.LEG_JOINTS)
], dtype=np.float32)


def synthetic_robot(time_s, joint_q=STANDING_Q14, linvel=(0.0, 0.0, 0.0), yaw=0.0, foot_z=(0.0, 0.0)) -> RobotState:
    """A RobotState with no physics behind it (upright pelvis at a given yaw)."""
    return RobotState(
        time_s=jnp.float32(time_s), pelvis_pos=jnp.array([0.0, 0.0, 1.0]),
        pelvis_quat=jnp.asarray(_quat_from_rpy(0.0, 0.0, yaw), jnp.float32),
        pelvis_linvel=jnp.asarray(linvel, jnp.float32), pelvis_angvel=jnp.zeros(3),
        joint_q=jnp.asarray(joint_q, jnp.float32), joint_dq=jnp.zeros(14),
        foot_pos=jnp.array([[0.0, 0.135, foot_z[0]], [0.0, -0.135, foot_z[1]]], jnp.float32), com_pos=jnp.zeros(3),
    )


def test_controller_and_policy_do_not_import_mujoco():
    code = (
        "import sys; import hzd_mjx.hzd.controller, hzd_mjx.hzd.pd, hzd_mjx.hzd.policy; "
        "bad = [m for m in sys.modules if m == 'mujoco' or m.startswith('mujoco.')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------------------------------
# Frames.


def test_euler_angles_rates_and_heading_velocity():
    for rpy in ([0.1, -0.2, 0.3], [-0.4, 0.3, -2.5], [0.0, 0.0, 0.0]):
        quat = jnp.asarray(_quat_from_rpy(*rpy), jnp.float32)
        np.testing.assert_allclose(frames.quat_to_rpy(quat), rpy, atol=1e-5)
    # Euler rates: integrate a body angular velocity for a short time and difference the angles.
    quat = _quat_from_rpy(0.2, -0.3, 0.5)
    omega, h = np.array([0.7, -0.4, 1.1]), 1e-4
    later = quat.copy()
    mujoco.mju_quatIntegrate(later, omega, h)
    rates = frames.rpy_rates(frames.quat_to_rpy(jnp.asarray(quat)), jnp.asarray(omega))
    fd = (np.asarray(frames.quat_to_rpy(jnp.asarray(later))) - np.asarray(frames.quat_to_rpy(jnp.asarray(quat)))) / h
    np.testing.assert_allclose(rates, fd, rtol=2e-3, atol=2e-3)
    # Heading frame: facing +y (yaw 90 deg), moving along world +y is moving forward.
    np.testing.assert_allclose(frames.heading_velocity(jnp.array([0.0, 0.4, 0.0]), jnp.pi / 2), [0.4, 0.0], atol=1e-6)
    np.testing.assert_allclose(frames.heading_velocity(jnp.array([0.3, 0.0, 0.0]), jnp.pi / 2), [0.0, -0.3], atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Regulators: worked values and their signs on the MuJoCo model.


def test_foot_placement_worked_values():
    kfp = jnp.array([0.2, 0.1, 0.3, 0.05])
    delta = regulators.foot_placement(kfp, jnp.array([0.6, -0.1]), jnp.array([0.6, -0.1]) - jnp.array([0.4, 0.1]), jnp.array([0.5, 0.0]))
    np.testing.assert_allclose(delta, [0.2 * 0.1 + 0.1 * 0.2, 0.3 * -0.1 + 0.05 * -0.2], atol=1e-6)
    weight, _ = regulators.placement_ramp(jnp.array([0.0, 0.49, 0.5, 0.6, 0.7, 1.0]), 0.2)
    np.testing.assert_allclose(weight, [0, 0, 0, 0.5, 1, 1], atol=1e-6)
    # The ramp's derivative matches its finite difference.
    w = lambda t: regulators.placement_ramp(t, 0.2)[0]  # noqa: E731
    np.testing.assert_allclose(regulators.placement_ramp(0.58, 0.2)[1], (w(0.581) - w(0.579)) / 0.002, rtol=1e-2)


def test_foot_placement_steps_towards_the_velocity_error(model):
    """Moving too fast forward (or left) puts the swing foot further forward (or left), either leg."""
    data = mujoco.MjData(model)
    kfp = jnp.array([0.3, 0.0, 0.3, 0.0])
    for error, axis in (((0.5, 0.0), 0), ((0.0, 0.3), 1), ((-0.4, 0.0), 0), ((0.0, -0.3), 1)):
        delta = np.asarray(regulators.foot_placement(kfp, jnp.asarray(error), jnp.zeros(2), jnp.zeros(2)))
        for side in names.SIDES:
            mujoco.mj_resetDataKeyframe(model, data, model.key(names.STANDING_KEYFRAME).id)
            mujoco.mj_kinematics(model, data)
            site = names.site_id(model, f"{side}-foot-pt")
            before = data.site_xpos[site].copy()
            data.qpos[model.jnt_qposadr[names.joint_id(model, f"{side}-hip-pitch")]] += delta[0]
            data.qpos[model.jnt_qposadr[names.joint_id(model, f"{side}-hip-roll")]] += delta[1]
            mujoco.mj_kinematics(model, data)
            moved = data.site_xpos[site] - before
            assert np.sign(moved[axis]) == np.sign(error[axis]) and abs(moved[axis]) > 0.02, (side, error, moved)


def _hold_and_push(model, layout, stance, fake_rpy, duration_s=0.1):
    """Standing on the floor under a PD hold of the standing posture, plus the torso torques computed
    for a pelvis orientation `fake_rpy` on the stance hip; returns the pelvis (roll, pitch, yaw) after."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(names.STANDING_KEYFRAME).id)
    mujoco.mj_forward(model, data)
    q_hold = data.qpos[layout.joint_qpos][MOTORS].copy()
    u = np.asarray(regulators.torso_torques(jnp.array([100.0, 0.0, 100.0, 0.0]), jnp.asarray(fake_rpy), jnp.zeros(3)))
    tau_ff = np.zeros(10)
    tau_ff[symmetry.leg_motor_index(stance, symmetry.HIP_ROLL)] = u[0]
    tau_ff[symmetry.leg_motor_index(stance, symmetry.HIP_PITCH)] = u[1]
    targets = PDTargets(q_des=q_hold, dq_des=np.zeros(10), kp=np.tile([400.0, 400, 400, 400, 100], 2),
                        kd=np.tile([10.0, 10, 10, 10, 2], 2), tau_ff=tau_ff)
    while data.time < duration_s:
        q, dq = data.qpos[layout.joint_qpos][MOTORS], data.qvel[layout.joint_qvel][MOTORS]
        tau = np.asarray(pd.pd_torque(targets, q, dq, layout.motor_torque_limit))
        data.ctrl[layout.motor_actuator] = tau / layout.motor_gear
        mujoco.mj_step(model, data)
    return np.asarray(frames.quat_to_rpy(jnp.asarray(data.qpos[3:7])))


def test_torso_torques_right_the_pelvis(model, layout):
    """Eqs. (6, 7) on the stance hip, feet on the floor: a pelvis rolled or pitched one way is turned back
    (compared with the same hold without the torques), in either stance."""
    for stance in (symmetry.LEFT, symmetry.RIGHT):
        base = _hold_and_push(model, layout, stance, [0.0, 0.0, 0.0])
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                fake = np.zeros(3)
                fake[axis] = 0.2 * sign
                change = _hold_and_push(model, layout, stance, fake) - base
                assert np.sign(change[axis]) == -sign and abs(change[axis]) > 5e-3, (stance, fake, change)


def _blade_pitch(model, data, side):
    """Toe-up pitch of the foot blade (heel site -> toe site line) in the world, rad."""
    toe = data.site_xpos[names.site_id(model, f"{side}-toe")]
    heel = data.site_xpos[names.site_id(model, f"{side}-heel")]
    line = toe - heel
    return np.arcsin(line[2] / np.linalg.norm(line))


def test_ankle_target_levels_the_swing_foot(model):
    """Eq. (8): with the foot joint at the computed target the blade is level (within 2 deg) at random leg
    poses with small hip roll and yaw and a tilted pelvis."""
    data = mujoco.MjData(model)
    cfg = ControllerConfig()
    rng = np.random.default_rng(0)
    for _ in range(10):
        mujoco.mj_resetDataKeyframe(model, data, model.key(names.STANDING_KEYFRAME).id)
        pitch = rng.uniform(-0.3, 0.3)
        data.qpos[3:7] = _quat_from_rpy(rng.uniform(-0.05, 0.05), pitch, rng.uniform(-1, 1))
        for side in names.SIDES:
            pose = {"hip-roll": rng.uniform(-0.05, 0.05), "hip-yaw": rng.uniform(-0.05, 0.05),
                    "hip-pitch": rng.uniform(-0.2, 1.1), "knee": rng.uniform(-2.2, -0.9),
                    "shin": rng.uniform(-0.05, 0.05), "tarsus": rng.uniform(0.9, 2.6)}
            chain = [pose[j] for j in ("hip-pitch", "knee", "shin", "tarsus")]
            q_foot, _ = regulators.swing_ankle_target(pitch, 0.0, jnp.asarray(chain), jnp.zeros(4), cfg.ankle_offset_rad)
            pose["foot"] = float(q_foot)
            for joint, value in pose.items():
                data.qpos[model.jnt_qposadr[names.joint_id(model, f"{side}-{joint}")]] = value
        mujoco.mj_kinematics(model, data)
        for side in names.SIDES:
            assert abs(np.degrees(_blade_pitch(model, data, side))) < 2.0, side
    # And a wrong offset is not level: the test can fail.
    q_foot, _ = regulators.swing_ankle_target(0.0, 0.0, jnp.asarray([0.5, -1.2, 0.0, 1.4]), jnp.zeros(4), 0.0)
    data.qpos[model.jnt_qposadr[names.joint_id(model, "left-foot")]] = float(q_foot)
    data.qpos[3:7] = [1, 0, 0, 0]
    mujoco.mj_kinematics(model, data)
    assert abs(np.degrees(_blade_pitch(model, data, "left"))) > 10


# ---------------------------------------------------------------------------------------------
# The tick, on synthetic states.


@pytest.fixture(scope="module")
def tick_fns(policy):
    """Jitted ticks for the default controller, one with fixed foot-placement gains, one swapping on touchdown."""
    # Degenerate bounds fix the decoded coefficients and gains whatever the network says.
    fixed_kfp = ControllerConfig(
        kfp_bounds=((0.2, 0.2), (0.1, 0.1), (0.3, 0.3), (0.0, 0.0)),
        alpha_bounds_rad=((0.0, 0.0), (0.0, 0.0), (0.5, 0.5), (-1.2, -1.2), (0.1, 0.1), (0.0, 0.0), (0.7, 0.7), (-1.5, -1.5)),
    )
    touchdown = ControllerConfig(touchdown_swap=True)
    nominal = dataclasses.replace(fixed_kfp, step_end_posture="nominal")
    leaky = dataclasses.replace(nominal, width_leak=0.3, lean_leak=0.5)
    return {
        name: (cfg, jax.jit(controller.make_tick_fn(cfg, policy, DT)))
        for name, cfg in (("default", ControllerConfig()), ("fixed_kfp", fixed_kfp), ("touchdown", touchdown),
                          ("nominal", nominal), ("leaky", leaky))
    }


def _joint_trajectory(t):
    """A smooth made-up joint motion around the standing pose, (14,)."""
    return STANDING_Q14 + 0.1 * np.sin(3.0 * t + np.arange(14)).astype(np.float32)


@pytest.mark.slow
def test_phase_swaps_start_posture_and_impact_invariance(tick_fns, theta):
    cfg, tick = tick_fns["default"]
    state = controller.init_state(cfg, synthetic_robot(0.0, _joint_trajectory(0.0)), jnp.zeros(3))
    assert int(state.stance) == symmetry.RIGHT
    swaps = []
    previous = state
    for i in range(1, 1101):
        t = i * DT
        q14 = _joint_trajectory(t)
        robot = synthetic_robot(t, q14)
        state, targets = tick(theta, state, robot, jnp.zeros(3))
        tau = float(controller.phase(cfg, state, robot.time_s))
        if int(state.step_count) != int(previous.step_count):
            swaps.append(t)
            q = q14[MOTORS]
            assert int(state.stance) == 1 - int(previous.stance)
            # Eq. (12): alpha[0] is the posture at the start of the step, and the targets start there.
            np.testing.assert_allclose(state.step_start_q, q, atol=1e-6)
            alpha = controller.bezier_coefficients(state)
            np.testing.assert_allclose(alpha[:, 0], symmetry.joints_to_role(jnp.asarray(q), state.stance), atol=1e-6)
            driven = [j for j in range(10) if j not in (4, 9)]
            np.testing.assert_allclose(np.asarray(targets.q_des)[driven], q[driven], atol=1e-5)
            # Impact invariance: the previous step's desired end posture, with the legs' roles swapped,
            # is the role posture the previous step began with.
            end = symmetry.role_to_joints(bezier(controller.bezier_coefficients(previous), 1.0), previous.stance, jnp.zeros(2))
            start_prev = symmetry.joints_to_role(previous.step_start_q, previous.stance)
            np.testing.assert_allclose(symmetry.joints_to_role(end, state.stance), start_prev, atol=1e-5)
            # ... so hip pitch and knee of the new swing leg end where the new stance leg started, roll and
            # yaw at their mirror image.
            np.testing.assert_allclose(alpha[4:8, 5], alpha[0:4, 0] * np.array([-1, -1, 1, 1]), atol=1e-6)
        else:
            # Eq. (3), with t^- the time of the latest swap seen here.
            assert tau == pytest.approx((t - (swaps[-1] if swaps else 0.0)) / 0.35, abs=1e-4)
        previous = state
    np.testing.assert_allclose(swaps, [0.35, 0.70, 1.05], atol=0.5 * DT)


def test_nominal_step_end_posture_carries_targets_not_measurements(tick_fns, theta):
    """step_end_posture = nominal: each step ends in the previous step's desired end posture with the legs'
    roles swapped, whatever the joints measured at the swap, so only the foot-placement offsets accumulate:
    the knees end every step where they began the first, the swing hip pitch gathers the pitch offsets."""
    cfg, tick = tick_fns["nominal"]
    q0 = _joint_trajectory(0.0)
    state = controller.init_state(cfg, synthetic_robot(0.0, q0), jnp.zeros(3))
    first_end = symmetry.role_to_joints(controller.bezier_coefficients(state)[:, 5], state.stance, jnp.zeros(2))
    previous, offsets = state, []
    command = jnp.array([0.3, -0.1, 0.0])
    for i in range(1, 1101):
        t = i * DT
        robot = synthetic_robot(t, _joint_trajectory(t)).replace(pelvis_linvel=jnp.array([0.1 * np.sin(t), 0.05, 0.0]))
        state, _ = tick(theta, state, robot, command)
        if int(state.step_count) != int(previous.step_count):
            expected = np.asarray(controller.end_posture(previous))
            np.testing.assert_allclose(state.step_mirror_q, expected, atol=1e-6)
            # ... which is the previous step's alpha[5] in joint coordinates plus its offsets (swing hip pitch, roll).
            desired = symmetry.role_to_joints(controller.bezier_coefficients(previous)[:, 5], previous.stance, jnp.zeros(2))
            swing_prev = 1 - int(previous.stance)
            desired = np.asarray(desired).copy()
            desired[[symmetry.leg_motor_index(swing_prev, symmetry.HIP_PITCH),
                     symmetry.leg_motor_index(swing_prev, symmetry.HIP_ROLL)]] += np.asarray(previous.foot_offset)
            driven = [j for j in range(10) if j not in (4, 9)]
            np.testing.assert_allclose(expected[driven], desired[driven], atol=1e-6)
            # The measured posture differs (the synthetic joints move freely), and alpha[0] follows it.
            np.testing.assert_allclose(state.step_start_q, _joint_trajectory(t)[MOTORS], atol=1e-6)
            assert np.max(np.abs(np.asarray(state.step_mirror_q) - np.asarray(state.step_start_q))) > 0.01
            offsets.append(np.asarray(previous.foot_offset))
            alpha = controller.bezier_coefficients(state)
            np.testing.assert_allclose(alpha[:, 5], symmetry.swap_roles(symmetry.joints_to_role(state.step_mirror_q, state.stance)),
                                       atol=1e-6)
            # Knees: the end posture of the first step, forever (no offsets act on them).
            knees = [symmetry.leg_motor_index(side, symmetry.KNEE) for side in (symmetry.LEFT, symmetry.RIGHT)]
            end = symmetry.role_to_joints(alpha[:, 5], state.stance, jnp.zeros(2))
            np.testing.assert_allclose(np.sort(np.asarray(end)[knees]), np.sort(np.asarray(first_end)[knees]), atol=1e-5)
            # Role coordinates: the swing hip pitch's end gathers every pitch offset so far.
            start_role = symmetry.joints_to_role(jnp.asarray(q0[MOTORS]), symmetry.RIGHT)
            total = sum(o[0] for o in offsets)
            np.testing.assert_allclose(float(alpha[6, 5]), float(start_role[2]) + total, atol=1e-5)
            assert abs(offsets[-1][0]) > 1e-3
        previous = state
    assert len(offsets) == 3


@pytest.mark.slow
def test_width_and_lean_leaks_shrink_the_carried_hip_rolls(tick_fns, theta):
    """width_leak / lean_leak: at each swap the carried end posture is the nominal one, except that its hip
    rolls lose those fractions of their width (r_left - r_right) / 2 and lean (r_left + r_right) / 2."""
    cfg, tick = tick_fns["leaky"]
    rolls = [symmetry.leg_motor_index(side, symmetry.HIP_ROLL) for side in (symmetry.LEFT, symmetry.RIGHT)]
    others = [j for j in range(10) if j not in rolls]
    state = controller.init_state(cfg, synthetic_robot(0.0, _joint_trajectory(0.0)), jnp.zeros(3))
    previous, swaps = state, 0
    for i in range(1, 1101):
        t = i * DT
        robot = synthetic_robot(t, _joint_trajectory(t)).replace(pelvis_linvel=jnp.array([0.1, 0.2 * np.sin(9.0 * t), 0.0]))
        state, _ = tick(theta, state, robot, jnp.array([0.3, -0.1, 0.0]))
        if int(state.step_count) != int(previous.step_count):
            nominal = np.asarray(controller.end_posture(previous))
            carried = np.asarray(state.step_mirror_q)
            np.testing.assert_allclose(carried[others], nominal[others], atol=1e-6)
            (left, right), (new_left, new_right) = nominal[rolls], carried[rolls]
            assert abs(left - right) > 1e-3 and abs(left + right) > 1e-3  # both parts present, so both are checked
            np.testing.assert_allclose(new_left - new_right, 0.7 * (left - right), atol=1e-6)
            np.testing.assert_allclose(new_left + new_right, 0.5 * (left + right), atol=1e-6)
            swaps += 1
        previous = state
    assert swaps == 3


def test_last_tick_of_a_step_aims_at_the_end_posture(tick_fns, theta):
    cfg, tick = tick_fns["default"]
    state = controller.init_state(cfg, synthetic_robot(0.0), jnp.zeros(3))
    for i in range(1, 350):
        state, targets = tick(theta, state, synthetic_robot(i * DT), jnp.zeros(3))
    assert int(state.step_count) == 0
    end = symmetry.role_to_joints(controller.bezier_coefficients(state)[:, 5], state.stance, jnp.zeros(2))
    driven = [j for j in range(10) if j not in (4, 9)]
    # One tick before tau = 1; the slope of a degree-5 curve over the bounds keeps the gap small.
    np.testing.assert_allclose(np.asarray(targets.q_des)[driven], np.asarray(end)[driven], atol=0.03)


def test_gains_feet_and_torso_terms(tick_fns, theta):
    cfg, tick = tick_fns["default"]
    robot = synthetic_robot(0.0)
    tilted = robot.replace(pelvis_quat=jnp.asarray(_quat_from_rpy(0.1, 0.1, 0.0), jnp.float32))
    state = controller.init_state(cfg, robot, jnp.zeros(3))
    state, targets = tick(theta, state, tilted.replace(time_s=jnp.float32(DT)), jnp.zeros(3))
    stance_foot, swing_foot = 9, 4  # right stance: right foot passive
    assert float(targets.kp[stance_foot]) == 0 and float(targets.kd[stance_foot]) == 0
    assert float(targets.kp[swing_foot]) == cfg.kp[4] and float(targets.kd[swing_foot]) > 0
    np.testing.assert_allclose(targets.kp[:4], cfg.kp[:4])
    np.testing.assert_allclose(targets.kd[:5], state.params.kd, rtol=1e-6)
    # Torso torques on the stance (right) hip roll and pitch only, with the righting signs.
    nonzero = np.flatnonzero(np.asarray(targets.tau_ff))
    np.testing.assert_array_equal(nonzero, [5, 7])
    assert float(targets.tau_ff[5]) > 0 and float(targets.tau_ff[7]) < 0
    # The swing (left) foot target levels the foot: Eq. (8) with the pelvis pitch.
    q = STANDING_Q14
    expected = 0.1 - (q[2] + q[3] + q[4] + q[5]) + cfg.ankle_offset_rad
    assert float(targets.q_des[swing_foot]) == pytest.approx(expected, abs=1e-4)


@pytest.mark.slow
def test_foot_placement_offsets_and_step_averages(tick_fns, theta):
    cfg, tick = tick_fns["fixed_kfp"]
    yaw = np.pi / 2
    world_v = (0.2, 0.5, 0.0)  # heading frame (facing +y): forward 0.5, lateral -0.2
    command = jnp.array([0.3, 0.0, 0.0])
    runs = {}
    # "on_command" moves at the commanded heading-frame velocity (0.3, 0): no foot-placement offset.
    for name, velocity in (("moving", world_v), ("on_command", (0.0, 0.3, 0.0))):
        state = controller.init_state(cfg, synthetic_robot(0.0, yaw=yaw, linvel=velocity), command)
        q_des = []
        for i in range(1, 400):
            state, targets = tick(theta, state, synthetic_robot(i * DT, yaw=yaw, linvel=velocity), command)
            q_des.append(np.asarray(targets.q_des))
            if i == 349:
                runs[f"{name}_offset"] = np.asarray(state.foot_offset)
        runs[name] = np.array(q_des)
        runs[f"{name}_state"] = state
    moving = runs["moving_state"]
    # Step-averaged (per-step mean) velocity and error, in the heading frame, after the first step.
    np.testing.assert_allclose(moving.avg_velocity, [0.5, -0.2], atol=1e-5)
    np.testing.assert_allclose(moving.avg_error, [0.2, -0.2], atol=1e-5)
    np.testing.assert_allclose(moving.mid_velocity, [0.5, -0.2], atol=1e-5)
    # Eqs. (4, 5) with Kpx = 0.2, Kdx = 0.1, Kpy = 0.3, Kdy = 0; no step k-1 in the first step.
    np.testing.assert_allclose(runs["moving_offset"], [0.2 * 0.2, 0.3 * -0.2], atol=1e-6)
    np.testing.assert_allclose(runs["on_command_offset"], 0.0, atol=1e-6)
    diff = runs["moving"] - runs["on_command"]
    swing_pitch, swing_roll = 2, 0  # right stance: left leg swings
    tick_index = lambda tau: int(round(tau * 350)) - 1  # noqa: E731
    assert np.all(diff[: tick_index(0.5), :] == 0)  # nothing before mid-step
    np.testing.assert_allclose(diff[tick_index(0.6), swing_pitch], 0.5 * 0.04, atol=1e-4)  # half-way up the ramp
    np.testing.assert_allclose(diff[tick_index(0.8), [swing_pitch, swing_roll]], [0.04, -0.06], atol=1e-5)
    others = [j for j in range(10) if j not in (swing_pitch, swing_roll)]
    np.testing.assert_allclose(diff[: tick_index(1.0), others], 0.0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("lateral_derivative", ["mid_step", "step_means"])
def test_lateral_derivative_differences_mid_steps_or_step_means(policy, theta, lateral_derivative):
    """Three steps at lateral velocities a, b, c (0.35 s each, yaw 0): at the third capture, Eq. (5) with Kpy 0.3,
    Kdy 0.2 is 0.3 c + 0.2 (c - b) from mid-step velocities, or 0.3 c + 0.2 (b - a) from the last two steps' means."""
    cfg = ControllerConfig(kfp_bounds=((0.0, 0.0), (0.0, 0.0), (0.3, 0.3), (0.2, 0.2)), lateral_derivative=lateral_derivative)
    tick = jax.jit(controller.make_tick_fn(cfg, policy, DT))
    a, b, c = 0.1, -0.25, 0.05
    velocity = lambda t: (0.0, (a, b, c)[min(int((t + 0.5 * DT) / cfg.step_time_s), 2)], 0.0)  # noqa: E731
    state = controller.init_state(cfg, synthetic_robot(0.0, linvel=velocity(0.0)), jnp.zeros(3))
    for i in range(1, 900):
        state, _ = tick(theta, state, synthetic_robot(i * DT, linvel=velocity(i * DT)), jnp.zeros(3))
    assert int(state.step_count) == 2 and bool(state.mid_captured)
    np.testing.assert_allclose(state.avg_velocity[1], b, atol=1e-5)
    np.testing.assert_allclose(state.avg_velocity_prev[1], a, atol=1e-5)
    derivative = c - b if lateral_derivative == "mid_step" else b - a
    np.testing.assert_allclose(state.foot_offset[1], 0.3 * c + 0.2 * derivative, atol=1e-5)


@pytest.mark.slow
def test_touchdown_swap(tick_fns, theta):
    for name, expected_swap in (("touchdown", 0.176), ("default", 0.35)):
        cfg, tick = tick_fns[name]
        state = controller.init_state(cfg, synthetic_robot(0.0), jnp.zeros(3))
        swap_time = None
        for i in range(1, 360):
            # The swing foot is always on the floor: a touchdown, once the step is half over.
            state, _ = tick(theta, state, synthetic_robot(i * DT, foot_z=(0.0, 0.0)), jnp.zeros(3))
            if int(state.step_count) == 1 and swap_time is None:
                swap_time = i * DT
        assert swap_time == pytest.approx(expected_swap, abs=0.5 * DT), name
    # With the swing foot in the air, no early swap.
    cfg, tick = tick_fns["touchdown"]
    state = controller.init_state(cfg, synthetic_robot(0.0), jnp.zeros(3))
    for i in range(1, 300):
        state, _ = tick(theta, state, synthetic_robot(i * DT, foot_z=(0.1, 0.0)), jnp.zeros(3))
    assert int(state.step_count) == 0


def test_observation_worked_values(policy):
    cfg = ControllerConfig()
    robot = synthetic_robot(0.0, linvel=(0.25, 0.0, 0.0)).replace(
        pelvis_quat=jnp.asarray(_quat_from_rpy(0.0, 0.1, 0.0), jnp.float32))
    state = controller.init_state(cfg, robot, jnp.array([0.25, 0.1, 0.0]))
    obs = controller.observation(policy.cfg, state, robot, jnp.array([0.25, 0.1, 0.0]))
    assert obs.shape == (12,)
    # vx 0.25 in [-1, 1.5] -> 0; vy 0.1 in [-0.5, 0.5] -> 0.1; pitch 0.1 in [-0.5, 0.5] -> 0.1.
    np.testing.assert_allclose(np.asarray(obs)[[0, 1, 2, 3, 4, 5, 7]], [0.0, 0.1, 0.0, 0.0, 0.0, -0.1, 0.1], atol=1e-5)


def _mirrored(robot: RobotState) -> RobotState:
    """The robot reflected in its sagittal plane (y -> -y): vectors (x, -y, z), axial vectors and the
    quaternion's axis (-x, y, -z), legs swapped with hip roll and yaw flipped (`symmetry`)."""
    flip = jnp.array([1.0, -1.0, 1.0])
    leg_signs = jnp.array([-1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0])  # roll, yaw flip; pitch ... foot do not
    legs = lambda q: jnp.concatenate([leg_signs * q[7:], leg_signs * q[:7]])  # noqa: E731
    return robot.replace(pelvis_pos=robot.pelvis_pos * flip, pelvis_quat=robot.pelvis_quat * jnp.array([1.0, -1.0, 1.0, -1.0]),
                         pelvis_linvel=robot.pelvis_linvel * flip, pelvis_angvel=-robot.pelvis_angvel * flip,
                         joint_q=legs(robot.joint_q), joint_dq=legs(robot.joint_dq), foot_pos=robot.foot_pos[::-1] * flip)


@pytest.mark.parametrize("mirror_observation", [False, True])
def test_mirror_observation_makes_left_stance_see_the_mirrored_right_stance(mirror_observation):
    """With the option, the policy in left stance on the mirrored robot (mirrored command and step
    averages too) sees exactly what it sees in right stance on the robot itself; without it, not."""
    policy_cfg = PolicyConfig(mirror_observation=mirror_observation)
    cfg = ControllerConfig()
    robot = synthetic_robot(0.3, linvel=(0.4, 0.2, 0.0)).replace(
        pelvis_quat=jnp.asarray(_quat_from_rpy(0.12, -0.05, 0.2), jnp.float32), pelvis_angvel=jnp.array([0.7, -0.3, 0.5]))
    command, flip = jnp.array([0.3, 0.15, 0.2]), jnp.array([1.0, -1.0, -1.0])
    right = controller.init_state(cfg, robot, command).replace(
        stance=jnp.int32(symmetry.RIGHT), avg_velocity=jnp.array([0.35, 0.1]), avg_error=jnp.array([0.05, -0.05]),
        heading_d=jnp.float32(0.1))
    left = right.replace(stance=jnp.int32(symmetry.LEFT), avg_velocity=right.avg_velocity * flip[:2],
                         avg_error=right.avg_error * flip[:2], heading_d=-right.heading_d)
    obs_right = np.asarray(controller.observation(policy_cfg, right, robot, command))
    obs_left = np.asarray(controller.observation(policy_cfg, left, _mirrored(robot), command * flip))
    lateral = policy_lib.MIRROR_SIGNS < 0
    assert np.all(np.abs(obs_right[lateral]) > 1e-3)  # every lateral input is non-zero here
    if mirror_observation:
        np.testing.assert_allclose(obs_left, obs_right, atol=1e-6)
    else:
        np.testing.assert_allclose(obs_left, obs_right * policy_lib.MIRROR_SIGNS, atol=1e-6)
    # Right stance is never mirrored.
    plain = controller.observation(PolicyConfig(), right, robot, command)
    np.testing.assert_allclose(obs_right, np.asarray(plain), atol=0)


@pytest.mark.slow
def test_jit_vmap_over_64_candidates_gives_finite_torques_within_limits(policy, layout):
    cfg = ControllerConfig()
    num = 64
    keys = jax.random.split(jax.random.key(1), 8)
    thetas = jax.vmap(policy.init)(jax.random.split(keys[0], num))
    thetas = thetas + jax.random.normal(keys[1], thetas.shape)  # far from the init: arbitrary networks

    def random_robot(key):
        k = jax.random.split(key, 8)
        quat = jax.random.normal(k[0], (4,)) * jnp.array([1.0, 0.2, 0.2, 0.5]) + jnp.array([3.0, 0, 0, 0])
        return RobotState(
            time_s=jax.random.uniform(k[1], (), maxval=2.0), pelvis_pos=jnp.array([0, 0, 0.9]) + 0.05 * jax.random.normal(k[2], (3,)),
            pelvis_quat=quat / jnp.linalg.norm(quat), pelvis_linvel=jax.random.normal(k[3], (3,)),
            pelvis_angvel=2.0 * jax.random.normal(k[4], (3,)),
            joint_q=jnp.asarray(STANDING_Q14) + 0.3 * jax.random.normal(k[5], (14,)),
            joint_dq=5.0 * jax.random.normal(k[6], (14,)),
            foot_pos=jax.random.uniform(k[7], (2, 3), maxval=0.2), com_pos=jnp.zeros(3),
        )

    robots = jax.vmap(random_robot)(jax.random.split(keys[2], num))
    commands = jax.random.uniform(keys[3], (num, 3), minval=-0.5, maxval=1.0)
    limit = jnp.asarray(layout.motor_torque_limit, jnp.float32)

    @jax.jit
    def batch(thetas, robots, commands):
        states = jax.vmap(lambda r, c: controller.init_state(cfg, r, c))(robots, commands)
        later = robots.replace(time_s=robots.time_s + 0.2)

        def one(theta, state, robot, command):
            state, targets = controller.tick(cfg, policy, theta, state, robot, command, DT)
            tau = pd.pd_torque(targets, robot.joint_q[jnp.array(MOTORS)], robot.joint_dq[jnp.array(MOTORS)], limit)
            return state, targets, tau

        return jax.vmap(one)(thetas, states, later, commands)

    shapes = jax.eval_shape(batch, thetas, robots, commands)
    assert shapes[1].q_des.shape == (num, 10) and shapes[2].shape == (num, 10)
    states, targets, tau = batch(thetas, robots, commands)
    for leaf in jax.tree.leaves((states, targets, tau)):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=np.float64)))
    assert np.all(np.abs(tau) <= limit + 1e-4)
    assert np.any(np.abs(tau) >= limit - 1e-3)  # the clip is exercised
    assert float(jnp.std(targets.q_des[:, 2])) > 0  # candidates differ


def test_pd_torque_formula_and_clip():
    targets = PDTargets(q_des=jnp.ones(10), dq_des=jnp.zeros(10), kp=jnp.full(10, 10.0), kd=jnp.full(10, 2.0),
                        tau_ff=jnp.full(10, 0.5))
    tau = pd.pd_torque(targets, jnp.zeros(10), jnp.ones(10), jnp.full(10, 100.0))
    np.testing.assert_allclose(tau, 10.0 - 2.0 + 0.5)
    np.testing.assert_allclose(pd.pd_torque(targets, jnp.zeros(10), jnp.ones(10), jnp.full(10, 3.0)), 3.0)
    np.testing.assert_allclose(pd.pd_torque(targets, jnp.full(10, 5.0), jnp.zeros(10), jnp.full(10, 3.0)), -3.0)


# ---------------------------------------------------------------------------------------------
# Closed loop in native MuJoCo.


def test_random_policy_takes_alternating_steps_in_mujoco(model, layout, tick_fns, theta):
    """1 s from the standing keyframe: the jitted tick every 1 ms, PD every 0.5 ms through the motors."""
    cfg, tick = tick_fns["default"]
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(names.STANDING_KEYFRAME).id)
    mujoco.mj_forward(model, data)
    substeps = int(round(DT / model.opt.timestep))
    assert substeps == 2
    command = jnp.zeros(3)
    state = controller.init_state(cfg, robot_state(model, data, layout), command)
    foot_start = data.site_xpos[layout.foot_sites][:, 2].copy()
    stances, lift = [], {}
    limit = layout.motor_torque_limit
    for _ in range(1000):
        state, targets = tick(theta, state, robot_state(model, data, layout), command)
        targets = jax.tree.map(np.asarray, targets)
        stance = int(state.stance)
        for _ in range(substeps):
            q, dq = data.qpos[layout.joint_qpos][MOTORS], data.qvel[layout.joint_qvel][MOTORS]
            tau = np.asarray(pd.pd_torque(targets, q, dq, limit))
            assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= limit + 1e-4)
            data.ctrl[layout.motor_actuator] = tau / layout.motor_gear
            mujoco.mj_step(model, data)
        swing = 1 - stance
        step = int(state.step_count)
        height = data.site_xpos[layout.foot_sites][swing, 2] - foot_start[swing]
        lift[step] = max(lift.get(step, -1.0), height)
        stances.append((round(data.time, 4), stance))
    times = np.array([t for t, _ in stances])
    sides = np.array([s for _, s in stances])
    changes = times[np.flatnonzero(np.diff(sides)) + 1]
    # Time-based swaps every t_step, alternating right, left, right.
    np.testing.assert_allclose(changes, [0.351, 0.701], atol=1.5 * DT)
    assert sides[0] == symmetry.RIGHT and sides[-1] == symmetry.RIGHT
    # The swing foot leaves the floor in each of the first two steps (left, then right).
    assert lift[0] > 0.015 and lift[1] > 0.015, lift
