"""The walking task as a brax env: jit, sizes, torque scaling, task reward and termination, NaN safety, PPO."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.robot import names
from hzd_mjx.task import brax_env, episode as episode_lib, observation, reward as reward_lib

# Every test here compiles the brax environment's jitted reset and step (tens of seconds each).
pytestmark = pytest.mark.slow

@pytest.fixture(scope="module")
def config():
    return config_lib.load_config(None, ["env.model_variant=feet", "env.solver_iterations=2", "env.ls_iterations=4"])


@pytest.fixture(scope="module")
def env(config):
    return brax_env.CassieWalkEnv(config)


@pytest.fixture(scope="module")
def reset_fn(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def step_fn(env):
    return jax.jit(env.step)


@pytest.fixture(scope="module")
def key():
    return jax.random.PRNGKey(3)


@pytest.fixture(scope="module")
def first(reset_fn, key):
    return reset_fn(key)


def _action(values) -> jax.Array:
    """A strongly typed float32 action, so that every step call hits the one compiled program."""
    return jnp.asarray(np.broadcast_to(np.asarray(values, np.float32), (brax_env.ACTION_SIZE,)))


def _motor_dofs(env) -> np.ndarray:
    return env.layout.joint_qvel[list(names.MOTOR_IN_JOINTS)]


@pytest.mark.slow
def test_reset_and_step_jit_and_give_finite_observations_of_the_declared_size(env, config, key, first, step_fn):
    assert env.observation_size == brax_env.OBSERVATION_SIZE == 42
    assert env.action_size == 10 and env.backend == "mjx"
    state = first
    for _ in range(3):
        state = step_fn(state, _action(0.1))
        assert state.obs.shape == (env.observation_size,)
        assert np.all(np.isfinite(np.asarray(state.obs)))
        assert state.reward.shape == () and state.done.shape == ()
        assert state.reward.dtype == jnp.float32 and state.done.dtype == jnp.float32
        assert float(state.done) == 0.0 and float(state.reward) > 0.0
    assert set(state.metrics) == set(first.metrics) == set(brax_env.METRIC_NAMES)
    np.testing.assert_allclose(float(state.pipeline_state.time), 3 * config.env.control_dt_s, rtol=1e-4)
    # The reset key is the episode key, as on the ES backends.
    jax.tree.map(np.testing.assert_array_equal, first.info["episode"], episode_lib.sample_episode(key, config.env))
    np.testing.assert_array_equal(np.asarray(first.obs[-3:]), np.asarray(first.info["episode"].command[0]))


def test_actions_become_torques_within_each_motors_limit(env, first, step_fn):
    action = _action([-3.0, -1.0, -0.5, -0.2, 0.0, 0.1, 0.3, 0.7, 1.0, 2.0])
    state = step_fn(first, action)
    applied = np.asarray(state.pipeline_state.qfrc_actuator)[_motor_dofs(env)]
    expected = np.clip(np.asarray(action), -1.0, 1.0) * env.torque_limit
    np.testing.assert_allclose(applied, expected, rtol=1e-5, atol=1e-4)
    assert np.all(np.abs(applied) <= env.torque_limit * (1 + 1e-6))


def test_reward_is_the_tasks_weighted_terms_at_the_new_state(env, config, first, step_fn):
    action = _action(np.linspace(-0.3, 0.3, brax_env.ACTION_SIZE))
    state = step_fn(first, action)
    data = state.pipeline_state
    robot = observation.robot_state(env.layout, data.time, data.qpos, data.qvel, data.site_xpos, data.subtree_com)
    command = episode_lib.command_at(state.info["episode"], robot.time_s)
    torque = np.asarray(action) * env.torque_limit
    terms = np.asarray(reward_lib.reward_terms(config.reward, robot, command, torque))
    expected = float(np.dot(np.asarray(reward_lib.weight_vector(config.reward)), terms)) + config.reward.alive_bonus
    np.testing.assert_allclose(float(state.reward), expected, rtol=1e-5)
    logged = np.array([float(state.metrics[f"reward_{name}"]) for name in config_lib.RewardConfig.TERMS])
    np.testing.assert_allclose(logged, terms, rtol=1e-5)
    assert terms[config_lib.RewardConfig.TERMS.index("torque")] < 1.0  # the applied torques were counted


def test_a_fallen_robot_is_done_with_zero_reward(env, first, step_fn):
    data = first.pipeline_state
    lifted = first.replace(pipeline_state=data.replace(qpos=data.qpos.at[2].set(1.3)))  # above the 1.1 m ceiling
    state = step_fn(lifted, _action(0.0))
    assert float(state.done) == 1.0 and float(state.reward) == 0.0
    assert float(state.metrics["diverged"]) == 0.0
    assert all(float(state.metrics[f"reward_{name}"]) == 0.0 for name in config_lib.RewardConfig.TERMS)


def test_diverged_physics_is_done_with_zero_reward_and_keeps_the_finite_state(env, first, step_fn):
    state = step_fn(first, _action(np.nan))  # NaN torques make MJX produce NaN
    assert float(state.done) == 1.0 and float(state.reward) == 0.0
    assert float(state.metrics["diverged"]) == 1.0
    assert np.all(np.isfinite(np.asarray(state.obs)))
    np.testing.assert_array_equal(np.asarray(state.pipeline_state.qpos), np.asarray(first.pipeline_state.qpos))


@pytest.mark.slow
def test_registration_happens_on_request_not_at_import(config):
    code = ("import brax.envs, hzd_mjx.task.brax_env as b; "
            "assert b.ENV_NAME not in brax.envs._envs; b.register(); assert b.ENV_NAME in brax.envs._envs")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    from brax import envs as brax_envs

    brax_env.register()
    made = brax_envs.get_environment(brax_env.ENV_NAME, config=config)
    assert isinstance(made, brax_env.CassieWalkEnv) and made.config == config


def test_a_model_with_another_timestep_is_refused(config):
    from hzd_mjx.robot import cassie

    model = cassie.make_model("feet", 2 * config.env.physics_dt_s)
    with pytest.raises(ValueError, match="timestep"):
        brax_env.CassieWalkEnv(config, model)


@pytest.mark.slow
def test_one_ppo_iteration_trains_on_the_env(env, first):
    from brax.training.agents.ppo import train as ppo

    num_envs, unroll_length = 4, 5
    steps_seen = []
    make_policy, params, metrics = ppo.train(
        environment=env,
        num_timesteps=num_envs * unroll_length,  # exactly one training step
        num_envs=num_envs,
        batch_size=num_envs,
        num_minibatches=1,
        num_updates_per_batch=1,
        unroll_length=unroll_length,
        episode_length=4,  # shorter than the unroll, so truncation and auto-reset run inside it
        num_evals=1,
        run_evals=False,  # skip compiling an evaluation program; metrics are the training losses
        max_devices_per_host=1,
        seed=0,
        progress_fn=lambda step, m: steps_seen.append(step),
    )
    assert steps_seen == [num_envs * unroll_length]
    leaves = jax.tree.leaves(params)
    assert leaves and all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    losses = {k: float(v) for k, v in metrics.items() if k.endswith("loss")}
    assert losses and all(np.isfinite(v) for v in losses.values()), metrics
    policy = make_policy(params, deterministic=True)
    action, _ = policy(first.obs, jax.random.PRNGKey(0))
    assert action.shape == (env.action_size,)
    assert np.all(np.abs(np.asarray(action)) <= 1.0)


def test_the_brax_env_refuses_randomization_with_one_line():
    config = config_lib.load_config(None, ["env.randomize.payload_kg=[0, 5]"])
    with pytest.raises(config_lib.ConfigError) as error:
        brax_env.CassieWalkEnv(config)
    assert str(error.value).startswith("config: env.randomize: the brax env") and "\n" not in str(error.value)
