"""The export (the numba kernel's controller for one robot) against the JAX version, on random inputs."""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx import export
from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.hzd import controller
from hzd_mjx.hzd.params import decode
from hzd_mjx.types import RobotState

TOL = dict(rtol=1e-4, atol=1e-5)  # both networks run in float32, summing in different orders
# The torso torques Kp * angle + Kd * rate of Eqs. (6, 7) can cancel to near 0 from terms of tens of N m, whose float32
# rounding (1e-6 of them) is then all that is left: their absolute tolerance is that of the terms.
TAU_FF_ATOL = 1e-4


def _config(**controller_fields) -> config_lib.Config:
    base = config_lib.Config()
    return dataclasses.replace(base, controller=dataclasses.replace(base.controller, **controller_fields))


def _theta(policy, seed: int) -> np.ndarray:
    """A policy away from its near-constant initialisation: init plus noise, so every output moves."""
    key_init, key_noise = jax.random.split(jax.random.PRNGKey(seed))
    theta = policy.init(key_init) + 0.3 * jax.random.normal(key_noise, (policy.num_params,))
    return np.asarray(theta, np.float32)


def _quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def _robot(rng: np.random.Generator, time_s: float, foot_heights=None) -> RobotState:
    heights = rng.uniform(0.0, 0.1, 2) if foot_heights is None else np.asarray(foot_heights)
    feet = np.stack([rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.3, 0.3, 2)])
    return RobotState(
        time_s=np.float32(time_s),
        pelvis_pos=rng.uniform([-1, -1, 0.8], [1, 1, 1.05]).astype(np.float32),
        pelvis_quat=_quat(*rng.uniform(-0.4, 0.4, 3)).astype(np.float32),
        pelvis_linvel=rng.uniform(-1.0, 1.0, 3).astype(np.float32),
        pelvis_angvel=rng.uniform(-2.0, 2.0, 3).astype(np.float32),
        joint_q=rng.uniform(-1.5, 1.5, 14).astype(np.float32),
        joint_dq=rng.uniform(-5.0, 5.0, 14).astype(np.float32),
        foot_pos=np.concatenate([feet, heights[:, None]], axis=1).astype(np.float32),
        com_pos=rng.uniform(-1, 1, 3).astype(np.float32),
    )


def _as_jax(template, tree):
    return jax.tree.map(lambda t, x: jnp.asarray(x, t.dtype), template, tree)


def _assert_close(jax_tree, numpy_tree, what: str) -> None:
    for path, (a, b) in zip(jax.tree_util.tree_flatten_with_path(jax_tree)[0],
                            zip(jax.tree.leaves(jax_tree), jax.tree.leaves(numpy_tree))):
        name = jax.tree_util.keystr(path[0])
        tol = dict(TOL, atol=TAU_FF_ATOL) if name.endswith("tau_ff") else TOL
        np.testing.assert_allclose(np.asarray(b, np.float64), np.asarray(a, np.float64), **tol, err_msg=f"{what}{name}")


@pytest.fixture(scope="module")
def policy():
    return policy_lib.make_policy(config_lib.Config().policy)


def test_policy_matches_jax(policy):
    rng = np.random.default_rng(0)
    apply = jax.jit(policy.apply)
    for seed in range(5):
        theta = _theta(policy, seed)
        network = export.make_controller(config_lib.Config(), theta).network
        for _ in range(20):
            obs = rng.uniform(-0.5, 0.5, policy.num_inputs).astype(np.float32)
            outputs = network(obs.astype(np.float64))
            np.testing.assert_allclose(outputs, np.asarray(apply(jnp.asarray(theta), jnp.asarray(obs))), **TOL)
            assert outputs.shape == (policy.num_outputs,) and np.all((outputs > 0) & (outputs < 1))


def test_init_state_matches_jax(policy):
    config = config_lib.Config()
    rng = np.random.default_rng(1)
    robot, command = _robot(rng, 0.25), np.float32([0.4, -0.1, 0.3])
    numpy_state = export.make_controller(config, _theta(policy, 0)).init_state(robot, command)
    _assert_close(controller.init_state(config.controller, robot, command), numpy_state.controller_state(), "state")


def _random_state(template: controller.ControllerState, rng: np.random.Generator, time_s: float, elapsed: float):
    """A controller state in the middle of some step: random sums, averages, offsets and parameters."""
    uniform = lambda low, high, shape=(): rng.uniform(low, high, shape)  # noqa: E731
    outputs = rng.uniform(0.0, 1.0, 45)
    return template.replace(
        stance=int(rng.integers(0, 2)), step_start_time_s=time_s - elapsed, step_start_q=uniform(-1.2, 1.2, 10),
        step_mirror_q=uniform(-1.2, 1.2, 10),
        step_count=int(rng.integers(0, 3)), velocity_sum=uniform(-20, 20, 2), error_sum=uniform(-20, 20, 2),
        num_samples=float(rng.integers(0, 40)), avg_velocity=uniform(-1, 1, 2), avg_error=uniform(-1, 1, 2),
        avg_velocity_prev=uniform(-1, 1, 2),
        mid_velocity=uniform(-1, 1, 2), mid_velocity_prev=uniform(-1, 1, 2), mid_captured=bool(rng.integers(0, 2)),
        foot_offset=uniform(-0.2, 0.2, 2), heading_d=uniform(-3, 3), turn_delta=uniform(-0.3, 0.3),
        params=decode(jnp.asarray(outputs), config_lib.Config().controller),
    )


@pytest.mark.slow
@pytest.mark.parametrize("touchdown_swap, step_end_posture, lateral_derivative, leak",
                         [(False, "measured", "mid_step", 0.0), (True, "measured", "mid_step", 0.0),
                          (False, "nominal", "mid_step", 0.0), (False, "nominal", "step_means", 0.2)])
def test_tick_matches_jax_on_random_states(policy, touchdown_swap, step_end_posture, lateral_derivative, leak):
    config = _config(touchdown_swap=touchdown_swap, step_end_posture=step_end_posture, lateral_derivative=lateral_derivative,
                     width_leak=leak, lean_leak=0.5 * leak)
    cfg, dt = config.controller, config.env.control_dt_s
    tick = jax.jit(controller.make_tick_fn(cfg, policy, dt))
    rng = np.random.default_rng(2 + touchdown_swap)
    template = controller.init_state(cfg, _robot(rng, 0.0), jnp.zeros(3))
    cases = 0
    for seed in range(3):
        theta = _theta(policy, seed)
        numpy_controller = export.make_controller(config, theta)
        while cases < 40 * (seed + 1):
            time_s, elapsed = rng.uniform(0.4, 2.0), rng.uniform(0.0, 0.4)
            heights = rng.uniform(0.0, 0.05, 2)
            tau = elapsed / cfg.step_time_s
            # Keep clear of the thresholds, where float32 and float64 may decide differently.
            if (abs(tau - 0.5) < 1e-3 or abs(elapsed - (cfg.step_time_s - 0.5 * dt)) < 1e-4
                    or np.any(np.abs(heights - cfg.touchdown_height_m) < 1e-4) or abs(elapsed - 0.5 * cfg.step_time_s) < 1e-4):
                continue
            robot = _robot(rng, time_s, heights)
            state = _random_state(template, rng, time_s, elapsed)
            command = rng.uniform([-0.5, -0.3, -0.5], [1.0, 0.3, 0.5]).astype(np.float32)
            state_np, targets_np = numpy_controller.tick(export.state_of(state), robot, command)
            state_jax, targets_jax = tick(jnp.asarray(theta), _as_jax(template, state), robot, jnp.asarray(command))
            _assert_close(targets_jax, targets_np, "targets")
            _assert_close(state_jax, state_np.controller_state(), "state")
            cases += 1


@pytest.mark.slow
@pytest.mark.parametrize("step_end_posture, lateral_derivative, mirror_observation, leak, yaw_rate",
                         [("measured", "mid_step", False, 0.0, 0.0), ("nominal", "mid_step", False, 0.0, 0.0),
                          ("nominal", "step_means", False, 0.0, 0.0), ("nominal", "step_means", True, 0.2, 0.0),
                          ("measured", "mid_step", True, 0.0, 0.4), ("nominal", "step_means", True, 0.2, -0.4)])
def test_tick_matches_jax_over_a_run_of_ticks(policy, step_end_posture, lateral_derivative, mirror_observation, leak,
                                              yaw_rate):
    """Many ticks in a row, each controller fed its own state, crossing leg swaps and mid-step captures (and,
    turning, the commanded heading, the heading feedback and the hip-yaw offsets).
    A step time off the tick grid keeps float32 and float64 on the same side of every threshold."""
    config = _config(step_time_s=0.3333, step_end_posture=step_end_posture, lateral_derivative=lateral_derivative,
                     width_leak=leak, lean_leak=0.5 * leak, heading_gain=0.5 if yaw_rate else 0.0)
    if mirror_observation:
        config = dataclasses.replace(config, policy=dataclasses.replace(config.policy, mirror_observation=True))
        policy = policy_lib.make_policy(config.policy)
    cfg, dt = config.controller, config.env.control_dt_s
    tick = jax.jit(controller.make_tick_fn(cfg, policy, dt))
    theta = _theta(policy, 7)
    numpy_controller = export.make_controller(config, theta)
    rng = np.random.default_rng(5)
    robot = _robot(rng, 0.0)
    command = np.float32([0.6, 0.1, yaw_rate])
    state_jax = controller.init_state(cfg, robot, command)
    state_np = numpy_controller.init_state(robot, command)
    for k in range(1, 800):
        robot = _robot(rng, k * dt)
        state_np, targets_np = numpy_controller.tick(state_np, robot, command)
        state_jax, targets_jax = tick(jnp.asarray(theta), state_jax, robot, jnp.asarray(command))
        _assert_close(targets_jax, targets_np, f"tick {k} targets")
        _assert_close(state_jax, state_np.controller_state(), f"tick {k} state")
    assert state_np.controller_state().step_count == 2
    if yaw_rate:
        assert abs(state_np.controller_state().turn_delta) > 1e-3 and abs(state_np.controller_state().heading_d) > 0.2


@pytest.mark.slow
def test_tick_returns_numpy_and_python_numbers_only():
    """No JAX array comes out of (or is needed by) the export's tick: 500 ticks from an all-zero policy."""
    config = config_lib.Config()
    numpy_controller = export.make_controller(config, np.zeros(5069, np.float32))
    robot = RobotState(time_s=0.0, pelvis_pos=np.zeros(3), pelvis_quat=np.array([1.0, 0, 0, 0]), pelvis_linvel=np.zeros(3),
                       pelvis_angvel=np.zeros(3), joint_q=np.zeros(14), joint_dq=np.zeros(14), foot_pos=np.zeros((2, 3)),
                       com_pos=np.zeros(3))
    state = numpy_controller.init_state(robot, [0.0, 0.0, 0.0])
    for k in range(500):
        state, targets = numpy_controller.tick(state, robot.replace(time_s=k * config.env.control_dt_s), [0.3, 0.0, 0.1])
    for leaf in jax.tree.leaves((tuple(state), targets, state.controller_state())):
        assert isinstance(leaf, (np.ndarray, np.generic, float, int, bool)) and not isinstance(leaf, jax.Array)
    assert np.all(np.isfinite(targets.q_des)) and state.controller_state().step_count == 1


def test_state_round_trips_through_the_kernel_rows(policy):
    """state_of and State.controller_state are inverses on every ControllerState field."""
    config = config_lib.Config()
    rng = np.random.default_rng(9)
    template = controller.init_state(config.controller, _robot(rng, 0.0), jnp.zeros(3))
    state = _random_state(template, rng, 1.0, 0.2)
    _assert_close(state, export.state_of(state).controller_state(), "state")


def test_bad_theta_names_the_expected_shape():
    with pytest.raises(ValueError, match=r"expected theta of shape \(5069,\)"):
        export.make_controller(config_lib.Config(), np.zeros(12))
