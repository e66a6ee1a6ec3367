"""The numba kernel's modules (`hzd_mjx.kernel`) against their JAX twins in `hzd/` and `task/`, one function at a
time, on random inputs.

Inputs are float32 numbers (so both twins see the same values); the kernel computes in float64, the JAX twin in
float32, so they agree to float32 rounding. Rules with thresholds (termination, the swap) are compared away from
their boundaries. The whole tick is compared along real trajectories in tests/test_native_kernel.py.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.backends import common
from hzd_mjx.hzd import bezier as jbezier
from hzd_mjx.hzd import controller as jcontroller
from hzd_mjx.hzd import frames as jframes
from hzd_mjx.hzd import params as jparams
from hzd_mjx.hzd import policy as jpolicy
from hzd_mjx.hzd import regulators as jregulators
from hzd_mjx.hzd import symmetry as jsymmetry
from hzd_mjx.hzd.pd import pd_torque
from hzd_mjx.kernel import bezier, controller, core, episode, frames, observation, params, pd, policy, regulators
from hzd_mjx.kernel import reward, state, symmetry, termination
from hzd_mjx.task import core as task_core
from hzd_mjx.task import episode as jepisode
from hzd_mjx.task import observation as jobservation
from hzd_mjx.task import reward as jreward
from hzd_mjx.task import termination as jtermination
from hzd_mjx.types import PDTargets, RobotState

RTOL, ATOL = 2e-5, 2e-6  # float32 rounding of the JAX twin
OVERRIDES = ["controller.width_leak=0.2", "controller.lean_leak=0.1", "controller.lateral_derivative=step_means",
             "policy.mirror_observation=true", "reward.step_vx=0.1", "reward.step_vy=0.05", "reward.alive_bonus=0.02"]


def close(got, expected, rtol=RTOL, atol=ATOL, err_msg=""):
    np.testing.assert_allclose(np.asarray(got, np.float64), np.asarray(expected, np.float64), rtol=rtol, atol=atol,
                               err_msg=err_msg)


def f32(x) -> np.ndarray:
    """x rounded to float32, held in float64: the same numbers for both twins."""
    return np.asarray(np.asarray(x, np.float32), np.float64)


@pytest.fixture(scope="module")
def setup():
    config = config_lib.load_config("walk", OVERRIDES)
    model = common.make_training_model(config)
    index = common.ModelIndex.of(model)
    task = task_core.make_task(config, index.layout)
    spec = core.make_spec(task, index.servo_ids)
    return config, model, index, task, spec


def random_robot(rng: np.random.Generator, tilt: float = 0.3) -> tuple[RobotState, observation.Robot]:
    """A random robot as the JAX RobotState (float32) and the kernel's Robot (the same numbers, float64)."""
    axis = rng.normal(size=3)
    angle = tilt * rng.uniform(-1.0, 1.0)
    quat = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis / np.linalg.norm(axis)])
    values = dict(time_s=f32(rng.uniform(0, 5)), pelvis_pos=f32([*rng.normal(0, 1, 2), rng.uniform(0.7, 1.15)]),
                  pelvis_quat=f32(quat), pelvis_linvel=f32(rng.normal(0, 0.5, 3)),
                  pelvis_angvel=f32(rng.normal(0, 1.0, 3)), joint_q=f32(rng.normal(0, 0.5, 14)),
                  joint_dq=f32(rng.normal(0, 2.0, 14)), foot_pos=f32(rng.normal(0, 0.15, (2, 3))),
                  com_pos=f32(rng.normal(0, 0.1, 3)))
    jax_robot = RobotState(**{k: jnp.asarray(v, jnp.float32) for k, v in values.items()})
    kernel_robot = observation.Robot(float(values["time_s"]), values["pelvis_pos"], values["pelvis_quat"],
                                     values["pelvis_linvel"], values["pelvis_angvel"], values["joint_q"],
                                     values["joint_dq"], np.ascontiguousarray(values["foot_pos"].reshape(-1)),
                                     values["com_pos"])
    return jax_robot, kernel_robot


def pelvis_frames(robot: observation.Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rpy, rates, velocity = np.zeros(3), np.zeros(3), np.zeros(2)
    frames.quat_to_rpy(robot.pelvis_quat, rpy)
    frames.rpy_rates(rpy, robot.pelvis_angvel, rates)
    frames.heading_velocity(robot.pelvis_linvel, rpy[2], velocity)
    return rpy, rates, velocity


def test_the_kernel_reads_the_shared_constants_from_hzd():
    assert bezier.BINOMIALS is jbezier.BINOMIALS and bezier.DERIVATIVE_BINOMIALS is jbezier.DERIVATIVE_BINOMIALS
    np.testing.assert_array_equal(jbezier.BINOMIALS, [math.comb(jbezier.DEGREE, k) for k in range(jbezier.NUM_COEFFS)])
    assert regulators.TORSO_PITCH_SIGN is jregulators.TORSO_PITCH_SIGN
    assert regulators.PLACEMENT_ROLL_SIGN is jregulators.PLACEMENT_ROLL_SIGN
    np.testing.assert_array_equal(symmetry.FLIP, jsymmetry.MIRROR_SIGNS)
    np.testing.assert_array_equal(controller.OBS_SIGNS, jpolicy.MIRROR_SIGNS)
    assert frames.MIN_COS_PITCH is jframes.MIN_COS_PITCH


@pytest.mark.slow
def test_the_packed_rows_hold_the_jax_structs_fields(setup):
    """Every float and int field is a field of ControllerState or Carry, with its size; pack_carry puts each value
    in its columns."""
    from hzd_mjx.backends import native_rows

    config, model, index, task, spec = setup
    theta = jnp.asarray(task.policy.init(jax.random.PRNGKey(0)))
    episodes = common.batch_episodes(task, jax.random.split(jax.random.PRNGKey(1), 2))
    qpos = np.asarray(common.batch_initial_qpos(index, episodes), np.float64)
    carry = jax.tree.map(np.asarray, common.make_batch_start(task, index, config.env.control_dt_s)(
        jnp.stack([theta, theta]), episodes, qpos, np.zeros((2, model.nv)), np.zeros((2, model.nsite, 3)),
        np.zeros((2, model.nbody, 3))))
    rng = np.random.default_rng(0)
    controller_state = carry.controller.replace(step_start_q=rng.normal(size=(2, 10)),
                                                foot_offset=rng.normal(size=(2, 2)), stance=np.array([0, 1]))
    carry = carry.replace(controller=controller_state, terms=rng.normal(size=(2, 10)), num_ticks=np.array([3, 4]))
    fs, ist = native_rows.pack_carry(carry)
    assert fs.shape == (2, state.FLOAT.size) and ist.shape == (2, state.INT.size)
    for rows, table in ((fs, state.FLOAT), (ist, state.INT)):
        for name, size in table.fields:
            owner = carry.controller if hasattr(carry.controller, name) else carry
            value = np.asarray(getattr(owner, name)).reshape(2, -1)
            assert value.shape[1] == size, name
            np.testing.assert_array_equal(rows[:, table[name]], value, err_msg=name)
    starts = [start for start in state.SCRATCH.at] + [state.SCRATCH.size]
    assert starts == sorted(starts) and len(set(starts)) == len(starts)  # no field overlaps another


def test_frames(setup):
    rng = np.random.default_rng(1)
    for _ in range(20):
        jax_robot, robot = random_robot(rng, tilt=1.2)
        rpy, rates, velocity = pelvis_frames(robot)
        expected_rpy = jframes.quat_to_rpy(jax_robot.pelvis_quat)
        close(rpy, expected_rpy)
        close(rates, jframes.rpy_rates(expected_rpy, jax_robot.pelvis_angvel), rtol=1e-4, atol=1e-5)
        close(velocity, jframes.heading_velocity(jax_robot.pelvis_linvel, expected_rpy[2]))


@pytest.mark.parametrize("tau", [0.0, 0.3, 0.5, 0.77, 1.0])
def test_bezier(tau):
    alpha = f32(np.random.default_rng(2).normal(0, 0.5, (8, 6)))
    tau_powers, rest_powers = np.zeros(6), np.zeros(6)
    bezier.powers(tau, tau_powers, rest_powers)
    flat = np.ascontiguousarray(alpha.reshape(-1))
    values, rates = np.zeros(8), np.zeros(8)
    bezier.curves(flat, 0.4, tau_powers, rest_powers, values, rates)
    close(values, jbezier.bezier(jnp.asarray(alpha, jnp.float32), tau))
    close(rates, jbezier.bezier_derivative(jnp.asarray(alpha, jnp.float32), tau) / 0.4, rtol=1e-4, atol=1e-5)
    for r in range(8):
        assert bezier.bezier(flat, r, tau_powers, rest_powers) == values[r]
    if tau in (0.0, 1.0):  # the curve's ends are its first and last coefficients
        np.testing.assert_array_equal(values, alpha[:, 0] if tau == 0.0 else alpha[:, 5])


@pytest.mark.parametrize("stance", [jsymmetry.LEFT, jsymmetry.RIGHT])
def test_symmetry(stance):
    rng = np.random.default_rng(3)
    q = f32(rng.normal(size=10))
    role, back, swapped = np.zeros(8), q.copy(), np.zeros(8)
    symmetry.joints_to_role(q, stance, role)
    np.testing.assert_array_equal(role, jsymmetry.joints_to_role(jnp.asarray(q, jnp.float32), stance))
    symmetry.role_to_joints(role, stance, back)
    np.testing.assert_array_equal(back, q)  # the inverse on the non-foot joints; the feet are left alone
    symmetry.swap_roles(role, swapped)
    np.testing.assert_array_equal(swapped, jsymmetry.swap_roles(jnp.asarray(role, jnp.float32)))
    mirrored = q.copy()
    symmetry.mirror(mirrored)
    np.testing.assert_array_equal(mirrored, jsymmetry.mirror(jnp.asarray(q, jnp.float32)))
    expected = jsymmetry.role_to_joints(jnp.asarray(role, jnp.float32), stance, jnp.asarray(q[[4, 9]], jnp.float32))
    np.testing.assert_array_equal(back, expected)
    assert symmetry.leg_motor_index(jsymmetry.RIGHT, jsymmetry.KNEE) == jsymmetry.leg_motor_index(1, jsymmetry.KNEE)


def test_regulators():
    rng = np.random.default_rng(4)
    for _ in range(10):
        kfp, kt, v_mid, v_change, v_des = (f32(rng.normal(size=n)) for n in (4, 4, 2, 2, 2))
        rpy, rates, joint_q, joint_dq = (f32(rng.normal(size=n)) for n in (3, 3, 14, 14))
        j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        close(regulators.foot_placement(kfp, v_mid, v_change, v_des), jregulators.foot_placement(
            j(kfp), j(v_mid), j(v_change), j(v_des)))
        close(regulators.torso_torques(kt, rpy, rates), jregulators.torso_torques(j(kt), j(rpy), j(rates)))
        tau = float(f32(rng.uniform(0, 1)))
        close(regulators.placement_ramp(tau, 0.2), jregulators.placement_ramp(tau, 0.2), rtol=1e-4, atol=1e-5)
        for swing in (0, 1):
            chain = swing * 7 + np.array(jsymmetry.PITCH_CHAIN)
            close(regulators.swing_ankle_target(rpy[1], rates[1], joint_q, joint_dq, swing, 0.1),
                  jregulators.swing_ankle_target(j(rpy[1]), j(rates[1]), j(joint_q[chain]), j(joint_dq[chain]), 0.1))


def test_pd_torque():
    rng = np.random.default_rng(5)
    arrays = [f32(rng.normal(0, s, 10)) for s in (0.5, 2.0, 300.0, 10.0, 20.0, 0.5, 2.0)]
    q_des, dq_des, kp, kd, tau_ff, q, dq = arrays
    limit = f32(np.full(10, 60.0))
    out = np.zeros(10)
    pd.pd_torque(q_des, dq_des, kp, kd, tau_ff, q, dq, limit, out)
    j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    expected = pd_torque(PDTargets(j(q_des), j(dq_des), j(kp), j(kd), j(tau_ff)), j(q), j(dq), j(limit))
    close(out, expected, rtol=1e-4, atol=1e-3)
    assert np.any(np.abs(out) == 60.0)  # the limit was reached somewhere


def test_params_decode(setup):
    config, _, _, _, spec = setup
    outputs = f32(np.random.default_rng(6).uniform(0, 1, jparams.NUM_OUTPUTS))
    decoded = outputs.copy()
    params.decode(decoded, spec.tables.output_low, spec.tables.output_span)
    expected = jparams.decode(jnp.asarray(outputs, jnp.float32), config.controller)
    close(decoded[jparams.ALPHA_FREE].reshape(8, 4), expected.alpha_free)
    for name, part in (("kd", jparams.KD), ("kfp", jparams.KFP), ("kt", jparams.KT)):
        close(decoded[part], getattr(expected, name), err_msg=name)


def test_policy(setup):
    config, _, _, task, spec = setup
    rng = np.random.default_rng(7)
    theta = np.asarray(task.policy.init(jax.random.PRNGKey(7)), np.float32)
    theta = theta + np.float32(0.3) * rng.normal(size=theta.shape).astype(np.float32)
    for _ in range(5):
        raw = f32(rng.normal(0, 1.0, 12))
        obs = raw.copy()
        policy.normalise(obs, spec.tables.input_low, spec.tables.input_span)
        expected_obs = jpolicy.normalise(config.policy, jnp.asarray(raw, jnp.float32))
        close(obs, expected_obs)
        out = np.zeros(jparams.NUM_OUTPUTS)
        t = spec.tables
        policy.apply(theta, f32(expected_obs), out, t.layer_sizes, t.bias_offset, t.kernel_offset)
        close(out, task.policy.apply(jnp.asarray(theta), jnp.asarray(expected_obs)), rtol=1e-5, atol=1e-6)


def test_observation_reads_the_robot_as_the_jax_task(setup):
    config, model, index, _, spec = setup
    rng = np.random.default_rng(8)
    qpos, qvel = f32(rng.normal(size=model.nq)), f32(rng.normal(size=model.nv))
    site_xpos, subtree_com = f32(rng.normal(size=(model.nsite, 3))), f32(rng.normal(size=(model.nbody, 3)))
    site_xpos[index.layout.foot_sites[1], 2] = np.nan  # read as 0, as jnp.nan_to_num
    w = np.zeros(state.SCRATCH.size)
    robot = observation.robot_state(spec.config, spec.tables, 0.25, qpos, qvel, site_xpos, subtree_com, w)
    expected = jobservation.robot_state(index.layout, 0.25, qpos, qvel, np.nan_to_num(site_xpos, nan=0.0), subtree_com)
    for name in RobotState.__dataclass_fields__:
        got = getattr(robot, name)
        want = np.asarray(getattr(expected, name), np.float64)
        np.testing.assert_array_equal(np.asarray(got).reshape(want.shape), want, err_msg=name)


def test_episode_schedules():
    rng = np.random.default_rng(9)
    commands = np.array([[0.0, 0.1, 0.0, 0.3], [1.0, 0.5, -0.1, 0.0], [2.5, -0.2, 0.2, -0.4]])
    pushes = np.array([[0.5, 0.2, 30.0, 0.0, 0.0], [0.6, 0.3, 0.0, -20.0, 5.0]])
    jax_episode = jepisode.from_schedules(commands, pushes)
    schedules = episode.Schedules(*(np.asarray(getattr(jax_episode, name), np.float64) for name in episode.Schedules._fields))
    for t in [0.0, 0.5, 0.55, 0.7, 0.8, 0.9, 1.0, 2.5, 3.0, *rng.uniform(0, 3, 20)]:
        t = float(f32(t))
        np.testing.assert_array_equal(episode.command_at(schedules, t), jepisode.command_at(jax_episode, t), err_msg=t)
        force = np.zeros(3)
        episode.push_force_at(schedules, t, force)
        np.testing.assert_array_equal(force, jepisode.push_force_at(jax_episode, jnp.float32(t)), err_msg=t)


def test_termination(setup):
    config, _, _, _, spec = setup
    rng = np.random.default_rng(10)
    env, outcomes = config.env, set()
    for _ in range(60):
        jax_robot, robot = random_robot(rng, tilt=1.2)
        rpy, _, _ = pelvis_frames(robot)
        distance = np.linalg.norm(robot.foot_pos[:3] - robot.foot_pos[3:])
        margins = [np.min(np.abs(np.abs(rpy) - env.max_abs_angle_rad)),
                   np.min(np.abs(robot.pelvis_pos[2] - np.asarray(env.pelvis_height_range_m))),
                   abs(distance - env.min_foot_distance_m)]
        if min(margins) < 1e-4:
            continue  # float32 and float64 may fall on either side
        cfg = spec.config
        checks = [(termination.tilted(cfg, rpy), jtermination.tilted(env, jax_robot)),
                  (termination.height_out_of_range(cfg, robot.pelvis_pos), jtermination.height_out_of_range(env, jax_robot)),
                  (termination.feet_too_close(cfg, robot.foot_pos), jtermination.feet_too_close(env, jax_robot)),
                  (termination.terminated(cfg, rpy, robot.pelvis_pos, robot.foot_pos),
                   jtermination.terminated(env, jax_robot))]
        for got, expected in checks:
            assert bool(got) == bool(expected)
        outcomes.add(bool(checks[-1][0]))
    assert outcomes == {True, False}


@pytest.mark.slow
def test_reward_terms(setup):
    config, _, _, _, spec = setup
    rng = np.random.default_rng(11)
    names = task_core.TASK_TERMS
    for _ in range(10):
        jax_robot, robot = random_robot(rng)
        rpy, _, velocity = pelvis_frames(robot)
        command, torque, step_error = f32(rng.normal(0, 0.5, 3)), f32(rng.normal(0, 30, 10)), f32(rng.normal(0, 0.3, 2))
        heading_d = float(f32(rng.normal(0, 3.0)))  # several turns' worth: the heading error wraps
        terms = np.zeros(len(names))
        reward.reward_terms(spec.config, robot, rpy, velocity, command, torque, step_error, heading_d, terms)
        j = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        expected = np.concatenate([jreward.reward_terms(config.reward, jax_robot, j(command), j(torque), j(heading_d)),
                                   jreward.step_terms(config.reward, j(step_error))])
        close(terms, expected, rtol=1e-4, atol=1e-6, err_msg=str(names))
        weights = jreward.weight_vector(config.reward, names)
        close(reward.total(spec.config, spec.tables.weights, terms), jnp.dot(weights, j(terms)) + config.reward.alive_bonus,
              rtol=1e-5)


def _controller_state(config, rng, stance):
    """A random ControllerState and the kernel's rows of it."""
    q = jnp.asarray(f32(rng.normal(0, 0.3, 10)), jnp.float32)
    base = jcontroller.init_state(config.controller, random_robot(rng)[0], jnp.zeros(3))
    values = {"stance": jnp.int32(stance), "step_start_time_s": jnp.float32(f32(0.1)), "step_start_q": q,
              "step_mirror_q": jnp.asarray(f32(rng.normal(0, 0.3, 10)), jnp.float32),
              "step_count": jnp.int32(3), "num_samples": jnp.float32(20.0),
              **{name: jnp.asarray(f32(rng.normal(0, 0.3, 2)), jnp.float32) for name in (
                  "velocity_sum", "error_sum", "avg_velocity", "avg_error", "avg_velocity_prev", "mid_velocity",
                  "mid_velocity_prev", "foot_offset")},
              "heading_d": jnp.float32(f32(rng.normal(0, 2.0))), "turn_delta": jnp.float32(f32(rng.normal(0, 0.1)))}
    jax_state = base.replace(**values)
    row, ist = np.zeros(state.FLOAT.size), np.zeros(state.INT.size, np.int64)
    for name, _ in state.FLOAT.fields:
        if hasattr(jax_state, name):
            row[state.FLOAT[name]] = np.asarray(getattr(jax_state, name), np.float64).reshape(-1)
    ist[state.I.stance], ist[state.I.step_count] = stance, 3
    return jax_state, row, ist


@pytest.mark.slow
@pytest.mark.parametrize("stance", [jsymmetry.LEFT, jsymmetry.RIGHT])
def test_controller_pieces(setup, stance):
    """observation (with input noise, mirrored in left stance), phase, swap_due, mid-step capture and the Bezier
    coefficients."""
    config, _, _, _, spec = setup
    rng = np.random.default_rng(12 + stance)
    jax_state, row, ist = _controller_state(config, rng, stance)
    jax_robot, robot = random_robot(rng)
    rpy, rates, _ = pelvis_frames(robot)
    command = f32(rng.normal(0, 0.5, 3))
    inputs, noise = np.zeros(12), f32(rng.normal(0, 0.05, 12))
    t = spec.tables
    controller.observation(spec.config, row, stance, command, rpy, rates, noise, t.input_low, t.input_span, inputs)
    close(inputs, jcontroller.observation(config.policy, jax_state, jax_robot, jnp.asarray(command, jnp.float32),
                                          jnp.asarray(noise, jnp.float32)), rtol=1e-4, atol=1e-5)
    for time_s in (0.1, 0.3, 0.45, 0.55):
        assert controller.phase(spec.config, row, time_s) == float(jcontroller.phase(config.controller, jax_state,
                                                                                       jnp.float32(time_s)))
        due = controller.swap_due(spec.config, row, stance, robot.foot_pos, time_s)
        assert due == bool(jcontroller.swap_due(config.controller, jax_state, jax_robot.replace(
            time_s=jnp.float32(time_s)), config.env.control_dt_s))
    kfp = f32(rng.normal(0, 0.2, 4))
    controller.capture_mid_step(spec.config, row, ist, 0.6, kfp, command[:2])
    captured = jcontroller.capture_mid_step(config.controller, jax_state, jnp.float32(0.6), jnp.asarray(kfp, jnp.float32),
                                            jnp.asarray(command[:2], jnp.float32))
    for name in ("mid_velocity", "mid_velocity_prev", "foot_offset"):
        close(row[state.FLOAT[name]], getattr(captured, name), rtol=1e-4, atol=1e-6, err_msg=name)
    assert ist[state.I.mid_captured] == 1 and bool(captured.mid_captured)
    alpha_free = f32(rng.normal(0, 0.3, 32))
    w = np.zeros(state.SCRATCH.size)
    alpha = controller.bezier_coefficients(row, stance, alpha_free, w)
    expected = jcontroller.bezier_coefficients(jax_state.replace(params=jax_state.params.replace(
        alpha_free=jnp.asarray(alpha_free.reshape(8, 4), jnp.float32))))
    np.testing.assert_array_equal(alpha.reshape(8, 6), np.asarray(expected, np.float64))


@pytest.mark.slow
@pytest.mark.parametrize("stance", [jsymmetry.LEFT, jsymmetry.RIGHT])
def test_turning_pieces(setup, stance):
    """The heading error's wrap, the step's turn (clipped or not), the swap's start posture and turn, and the
    targets' hip-yaw offsets, against the JAX twin."""
    config, _, _, _, spec = setup
    rng = np.random.default_rng(20 + stance)
    for angle in (*rng.uniform(-20, 20, 20), 0.0, 1.0, -1.0, math.pi / 2):
        close(frames.wrap_angle(float(f32(angle))), jframes.wrap_angle(jnp.float32(angle)), rtol=1e-5, atol=2e-6)
    cfg = config.controller
    for gain, turn_max in ((0.0, 0.3), (0.7, 0.3), (0.7, 0.05)):
        args = [float(f32(x)) for x in (rng.normal(0, 4), rng.normal(0, 4), rng.normal(0, 0.6))]
        got = regulators.turn_delta(*args, cfg.step_time_s, gain, turn_max)
        close(got, jregulators.turn_delta(*map(jnp.float32, args), cfg.step_time_s, gain, turn_max), rtol=1e-5, atol=2e-6)
        assert abs(got) <= turn_max
    close(regulators.turn_offsets(0.2, 0.3), jregulators.turn_offsets(jnp.float32(0.2), jnp.float32(0.3)))
    jax_state, row, ist = _controller_state(config, rng, stance)
    jax_robot, robot = random_robot(rng)
    rpy, rates, _ = pelvis_frames(robot)
    yaw_rate = float(f32(0.4))
    w = np.zeros(state.SCRATCH.size)
    w[state.W.q] = np.asarray(jax_robot.joint_q, np.float64)[list(jsymmetry.MOTOR_IN_JOINTS)]
    controller.swap(spec.config, row, ist, w[state.W.q], float(robot.time_s), rpy[2], yaw_rate, w[state.W.start_q])
    swapped = jcontroller.swap(cfg, jax_state, jax_robot, jnp.float32(rpy[2]), jnp.float32(yaw_rate))
    for name in ("turn_delta", "step_start_q", "step_mirror_q"):
        close(row[state.FLOAT[name]], getattr(swapped, name), rtol=1e-4, atol=1e-6, err_msg=name)
    assert abs(row[state.F.turn_delta]) > 1e-3
    tau = 0.3
    w[state.W.rpy], w[state.W.rates] = rpy, rates
    alpha_free = f32(rng.normal(0, 0.3, 32))
    alpha = controller.bezier_coefficients(row, 1 - stance, alpha_free, w)
    controller.joint_targets(spec.config, row, robot.joint_q, robot.joint_dq, 1 - stance, tau, alpha, w)
    jax_swapped = swapped.replace(params=swapped.params.replace(alpha_free=jnp.asarray(alpha_free.reshape(8, 4), jnp.float32)))
    q = jnp.asarray(w[state.W.q], jnp.float32)
    q_des, dq_des = jcontroller.joint_targets(cfg, jax_swapped, jax_robot, q, jnp.asarray(rpy, jnp.float32),
                                              jnp.asarray(rates, jnp.float32), jnp.float32(tau))
    close(w[state.W.q_des], q_des, rtol=1e-4, atol=1e-5)
    close(w[state.W.dq_des], dq_des, rtol=1e-4, atol=1e-4)


def test_the_cache_stamp_covers_every_compiled_source():
    """numba's cache of a kernel function is stamped with all the kernel's sources (kernel/numba_cache.py): an edit to
    any one recompiles every function that may have inlined it."""
    from numba.core import caching

    from hzd_mjx.backends import native_ffi
    from hzd_mjx.kernel import numba_cache

    assert all(cls in caching.CacheImpl._locator_classes for cls in numba_cache.LOCATORS)
    stamped = {name for name, _ in numba_cache.source_stamp()}
    assert {"kernel/bezier.py", "kernel/core.py", "backends/native_ffi.py", "backends/native_loops.py", "hzd/regulators.py"} <= stamped
    for function in (core.tick_one, bezier.curves, native_ffi.steps):
        locator = function._cache._impl._locator
        assert type(locator) in numba_cache.LOCATORS, function
        assert locator.get_source_stamp() == numba_cache.source_stamp()


def test_the_kernel_config_holds_every_scalar_of_the_config_sections():
    """`core.make_config` derives the kernel's scalars from the config dataclasses: each bool, int and float
    field of env, controller, policy and reward under its name and type, and the derived values."""
    config = config_lib.load_config("walk", ["controller.step_end_posture=nominal", "controller.width_leak=0.2"])
    kernel_config = core.make_config(config, 3)
    count = 0
    for section in ("env", "controller", "policy", "reward"):
        for name, value in vars(getattr(config, section)).items():
            if isinstance(value, (bool, int, float)):
                assert getattr(kernel_config, name) == value and type(getattr(kernel_config, name)) is type(value), name
                count += 1
    assert count >= 40
    assert kernel_config.pelvis_body == 3 and kernel_config.nominal_end and kernel_config.leak
    assert (kernel_config.pelvis_height_low_m, kernel_config.pelvis_height_high_m) == tuple(config.env.pelvis_height_range_m)
    assert kernel_config.step_means_derivative == (config.controller.lateral_derivative == "step_means")
