"""The walking task: reward terms, termination rules, episode schedules."""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.task import episode as episode_lib
from hzd_mjx.task import reward, termination
from hzd_mjx.types import RobotState


def _robot(**changes) -> RobotState:
    base = dict(
        time_s=jnp.asarray(0.0),
        pelvis_pos=jnp.array([0.0, 0.0, 0.95]),
        pelvis_quat=jnp.array([1.0, 0.0, 0.0, 0.0]),
        pelvis_linvel=jnp.zeros(3),
        pelvis_angvel=jnp.zeros(3),
        joint_q=jnp.zeros(14),
        joint_dq=jnp.zeros(14),
        foot_pos=jnp.array([[0.0, 0.135, 0.0], [0.0, -0.135, 0.0]]),
        com_pos=jnp.array([0.0, 0.0, 0.9]),
    )
    base.update(changes)
    return RobotState(**base)


def _quat_about(axis: int, angle: float) -> jnp.ndarray:
    quat = np.zeros(4)
    quat[0] = np.cos(angle / 2)
    quat[1 + axis] = np.sin(angle / 2)
    return jnp.asarray(quat)


def test_reward_config_keys_match_terms_one_to_one():
    weight_fields = {f.name for f in dataclasses.fields(config_lib.RewardConfig) if f.name in config_lib.RewardConfig.TERMS}
    assert set(reward.TERMS) == set(config_lib.RewardConfig.TERMS) == weight_fields
    assert list(reward.TERMS) == list(config_lib.RewardConfig.TERMS)
    assert len(reward.TERMS) == 8


def test_reward_terms_perfect_and_bounded():
    cfg = config_lib.RewardConfig()
    robot = _robot(foot_pos=jnp.array([[0.0, cfg.foot_distance_target_m / 2, 0.0], [0.0, -cfg.foot_distance_target_m / 2, 0.0]]),
                   pelvis_pos=jnp.array([0.0, 0.0, cfg.height_target_m]))
    terms = reward.reward_terms(cfg, robot, jnp.zeros(3), jnp.zeros(10))
    np.testing.assert_allclose(terms, np.ones(8), atol=1e-6)
    moving = _robot(pelvis_linvel=jnp.array([0.5, -0.2, 0.0]), pelvis_angvel=jnp.array([1.0, 0.0, 0.0]),
                    pelvis_quat=_quat_about(1, 0.2), pelvis_pos=jnp.array([0.3, 0.0, 0.8]))
    terms = np.asarray(reward.reward_terms(cfg, moving, jnp.array([0.0, 0.0, 0.0]), jnp.full(10, 20.0)))
    assert np.all((terms >= 0) & (terms <= 1))
    assert np.all(terms[[0, 1, 2, 3, 5, 6]] < 1)  # the terms this state violates
    # vx tracking: exp(-scale * 0.5^2) exactly.
    assert terms[0] == pytest.approx(np.exp(-cfg.vx_scale * 0.25), rel=1e-5)


def test_turning_reward_scores_the_heading_error_and_the_yaw_rate_error():
    """The orientation term scores wrap(yaw - heading_d), the angular-velocity term (wz - commanded yaw rate): a
    robot turned to its commanded heading and turning at the commanded rate scores 1 on both (wrapped: a
    heading two turns on is the same heading); the same robot against a zero command does not."""
    cfg = config_lib.RewardConfig()
    turned = _robot(pelvis_quat=_quat_about(2, 0.7), pelvis_angvel=jnp.array([0.0, 0.0, 0.4]))
    index = [config_lib.RewardConfig.TERMS.index(name) for name in ("orientation", "angvel")]
    for heading_d in (0.7, 0.7 + 4 * np.pi, 0.7 - 2 * np.pi):
        terms = np.asarray(reward.reward_terms(cfg, turned, jnp.array([0.0, 0.0, 0.4]), jnp.zeros(10), heading_d))
        np.testing.assert_allclose(terms[index], 1.0, atol=1e-5)
    terms = np.asarray(reward.reward_terms(cfg, turned, jnp.zeros(3), jnp.zeros(10)))
    assert terms[index[0]] == pytest.approx(np.exp(-cfg.orientation_scale * 0.49), rel=1e-4)
    assert terms[index[1]] == pytest.approx(np.exp(-cfg.angvel_scale * 0.16), rel=1e-4)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        reward.reward_terms(cfg, turned, jnp.zeros(2), jnp.zeros(10))


def test_step_terms_score_the_last_steps_mean_error():
    cfg = config_lib.RewardConfig(step_velocity_scale=8.0)
    np.testing.assert_allclose(reward.step_terms(cfg, jnp.zeros(2)), np.ones(2))
    np.testing.assert_allclose(reward.step_terms(cfg, jnp.array([0.5, -0.25])), np.exp(-8.0 * np.array([0.25, 0.0625])), rtol=1e-6)
    assert list(np.asarray(reward.weight_vector(config_lib.RewardConfig(step_vy=0.3),
                                                config_lib.RewardConfig.STEP_TERMS))) == pytest.approx([0.0, 0.3])


@pytest.mark.slow
def test_task_tick_adds_the_step_terms_to_the_reward():
    """Only step_vx weighted: each tick's reward is exactly exp(-scale * avg_error_x^2) of the controller state
    the tick returns, and the carry's term sums have the paper's 8 terms then the 2 step terms."""
    import mujoco

    from hzd_mjx.backends import common
    from hzd_mjx.hzd.policy import make_policy
    from hzd_mjx.task import core

    zero = {f"reward.{name}=0" for name in config_lib.RewardConfig.TERMS}
    config = config_lib.load_config(None, sorted(zero) + ["reward.step_vx=1", "reward.step_velocity_scale=4"])
    model = common.make_training_model(config)
    index = common.ModelIndex.of(model)
    task = core.make_task(config, index.layout)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot = common.robot_from_arrays(index, jnp.asarray(0.0), *(jnp.asarray(x, jnp.float32) for x in
                                                               (data.qpos, data.qvel, data.site_xpos, data.subtree_com)))
    theta = make_policy(config.policy).init(jax.random.key(0))
    episode = task.sample_episode(jax.random.key(1))
    carry = task.start(theta, episode, robot)
    carry, _, _ = task.tick(theta, carry, robot, episode, jnp.asarray(True))
    assert core.TASK_TERMS == config_lib.RewardConfig.TERMS + ("step_vx", "step_vy")
    assert carry.terms.shape == (10,)
    error_x = float(carry.controller.avg_error[0])
    assert abs(error_x) > 0.05  # the command is not met at rest, so the term is informative
    assert float(carry.total) == pytest.approx(np.exp(-4.0 * error_x**2), rel=1e-5)


def test_negative_reward_weight_is_rejected():
    with pytest.raises(config_lib.ConfigError, match="reward.vx"):
        config_lib.load_config(None, ["reward.vx=-1"])
    with pytest.raises(config_lib.ConfigError, match="reward.step_vy"):
        config_lib.load_config(None, ["reward.step_vy=-0.1"])


def test_unknown_lateral_derivative_is_rejected():
    with pytest.raises(config_lib.ConfigError, match="controller.lateral_derivative.*mid_step, step_means"):
        config_lib.load_config(None, ["controller.lateral_derivative=both"])


def test_unknown_step_end_posture_is_rejected():
    with pytest.raises(config_lib.ConfigError, match="controller.step_end_posture.*measured, nominal"):
        config_lib.load_config(None, ["controller.step_end_posture=target"])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_termination_on_tilt(axis):
    cfg = config_lib.EnvConfig()
    assert not bool(termination.tilted(cfg, _robot(pelvis_quat=_quat_about(axis, 0.45))))
    assert bool(termination.tilted(cfg, _robot(pelvis_quat=_quat_about(axis, 0.55))))
    assert bool(termination.tilted(cfg, _robot(pelvis_quat=_quat_about(axis, -0.55))))


def test_termination_on_height():
    cfg = config_lib.EnvConfig()
    for z, expected in ((0.95, False), (0.76, False), (0.74, True), (1.12, True)):
        robot = _robot(pelvis_pos=jnp.array([0.0, 0.0, z]))
        assert bool(termination.height_out_of_range(cfg, robot)) is expected, z
        assert bool(termination.terminated(cfg, robot)) is expected, z


def test_termination_on_feet_distance():
    cfg = config_lib.EnvConfig()
    close = _robot(foot_pos=jnp.array([[0.0, 0.02, 0.0], [0.0, -0.02, 0.0]]))
    apart = _robot(foot_pos=jnp.array([[0.0, 0.03, 0.0], [0.0, -0.03, 0.0]]))
    assert bool(termination.feet_too_close(cfg, close))
    assert not bool(termination.feet_too_close(cfg, apart))
    assert set(termination.RULES) == {"tilted", "height", "feet_too_close"}


def test_command_and_push_schedules():
    episode = episode_lib.from_schedules(np.array([[0.0, 0.5, 0.0, 0.2], [2.0, -0.5, 0.3, -0.1]]),
                                         np.array([[1.0, 0.1, 25.0, 0.0, 0.0], [1.05, 0.1, 0.0, 5.0, 0.0]]))
    np.testing.assert_allclose(episode_lib.command_at(episode, 1.99), [0.5, 0.0, 0.2])
    np.testing.assert_allclose(episode_lib.command_at(episode, 2.0), [-0.5, 0.3, -0.1])
    # The commanded heading integrates the yaw rate: 0.2 rad/s for 2 s, then -0.1 rad/s.
    for t, heading in ((0.0, 0.0), (1.0, 0.2), (2.0, 0.4), (3.0, 0.3)):
        assert float(episode_lib.commanded_heading(episode, t)) == pytest.approx(heading, abs=1e-6)
    with pytest.raises(ValueError, match=r"\[t, vx, vy, yaw_rate\]"):
        episode_lib.from_schedules(np.array([[0.0, 0.5, 0.0]]), np.zeros((0, 5)))
    np.testing.assert_allclose(episode_lib.push_force_at(episode, 0.99), [0, 0, 0])
    np.testing.assert_allclose(episode_lib.push_force_at(episode, 1.02), [25, 0, 0])
    np.testing.assert_allclose(episode_lib.push_force_at(episode, 1.07), [25, 5, 0])
    np.testing.assert_allclose(episode_lib.push_force_at(episode, 1.12), [0, 5, 0])


@pytest.mark.slow
def test_sampled_episodes_respect_ranges_and_keys():
    cfg = config_lib.EnvConfig(command_resample_s=2.0, episode_steps=10000, push_probability=1.0)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    episodes = jax.vmap(lambda k: episode_lib.sample_episode(k, cfg))(keys)
    assert episodes.command.shape == (64, 3, 3)
    np.testing.assert_array_equal(episodes.command[..., 2], 0.0)  # no turning by default
    assert np.all((episodes.command[..., 0] >= -0.5) & (episodes.command[..., 0] <= 1.0))
    assert np.all(np.abs(episodes.command[..., 1]) <= 0.3)
    force = np.linalg.norm(episodes.push_force_N[:, 0], axis=-1)
    assert np.all(force <= 50.0 + 1e-4) and np.any(force > 1.0)
    again = episode_lib.sample_episode(keys[5], cfg)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a[5], b), episodes, again)


@pytest.mark.slow
def test_yaw_rate_commands_come_from_their_own_stream():
    """env.command_yaw_rate_range: uniform yaw rates in it, with the zero / edge probabilities too, and every other
    draw of the episode the same as without turning."""
    plain_cfg = config_lib.EnvConfig(command_resample_s=2.0, episode_steps=10000, push_probability=1.0,
                                     command_zero_probability=0.2, command_edge_probability=0.3)
    cfg = dataclasses.replace(plain_cfg, command_yaw_rate_range=(-0.5, 0.3))
    keys = jax.random.split(jax.random.PRNGKey(5), 500)
    plain = jax.vmap(lambda k: episode_lib.sample_episode(k, plain_cfg))(keys)
    turning = jax.vmap(lambda k: episode_lib.sample_episode(k, cfg))(keys)
    yaw_rate = np.asarray(turning.command[..., 2])
    assert np.all((yaw_rate >= -0.5) & (yaw_rate <= 0.3)) and yaw_rate.std() > 0.1
    zero, edge = yaw_rate == 0.0, (yaw_rate == np.float32(-0.5)) | (yaw_rate == np.float32(0.3))
    assert abs(zero.mean() - 0.2) < 0.04 and abs(edge.mean() - 0.3) < 0.04, (zero.mean(), edge.mean())
    np.testing.assert_array_equal(np.asarray(turning.command[..., :2]), np.asarray(plain.command[..., :2]))
    for field in ("joint_noise_rad", "height_noise_m", "command_t_s", "push_t_s", "push_force_N", "latency_steps", "noise_seed"):
        np.testing.assert_array_equal(np.asarray(getattr(turning, field)), np.asarray(getattr(plain, field)), err_msg=field)
    with pytest.raises(config_lib.ConfigError, match=r"^config: env.command_yaw_rate_range: expected \[low, high\]"):
        config_lib.from_dict({"env": {"command_yaw_rate_range": [0.5, -0.5]}})


@pytest.mark.slow
def test_commands_at_zero_and_at_the_ranges_ends_with_their_probabilities():
    """env.command_zero_probability / command_edge_probability: each component is 0 or an end of its range that
    often, a uniform draw otherwise (the same one as without them), and nothing else in the episode changes."""
    from hzd_mjx.evaluate import suite as suite_lib

    uniform_cfg = config_lib.EnvConfig(command_resample_s=3.0, episode_steps=7500, physics_dt_s=0.002, control_dt_s=0.002)
    cfg = dataclasses.replace(uniform_cfg, command_zero_probability=0.2, command_edge_probability=0.3)
    keys = jax.random.split(jax.random.PRNGKey(3), 2000)
    uniform = jax.vmap(lambda k: episode_lib.sample_episode(k, uniform_cfg))(keys)
    mixed = jax.vmap(lambda k: episode_lib.sample_episode(k, cfg))(keys)
    for axis, (low, high) in enumerate((cfg.command_vx_range, cfg.command_vy_range)):
        drawn, plain = np.asarray(mixed.command[..., axis]), np.asarray(uniform.command[..., axis])
        zero, edge = drawn == 0.0, (drawn == np.float32(low)) | (drawn == np.float32(high))
        assert abs(zero.mean() - 0.2) < 0.02 and abs(edge.mean() - 0.3) < 0.02, (axis, zero.mean(), edge.mean())
        assert abs((drawn == np.float32(high)).mean() - 0.15) < 0.02  # either end, equally likely
        kept = ~(zero | edge)
        np.testing.assert_array_equal(drawn[kept], plain[kept])
        assert abs(kept.mean() - 0.5) < 0.02
    for field in ("joint_noise_rad", "height_noise_m", "command_t_s", "push_t_s", "push_force_N", "latency_steps", "noise_seed"):
        np.testing.assert_array_equal(np.asarray(getattr(mixed, field)), np.asarray(getattr(uniform, field)), err_msg=field)
    # Reversals of the lateral command (a change of 0.5 m/s or more between segments) become common.
    reversals = lambda e: (np.abs(np.diff(np.asarray(e.command[..., 1]), axis=1)) >= 0.5).mean()  # noqa: E731
    assert reversals(mixed) > 3 * reversals(uniform)
    with pytest.raises(config_lib.ConfigError, match=r"^config: env.command_edge_probability: with env.command_zero"):
        config_lib.from_dict({"env": {"command_zero_probability": 0.6, "command_edge_probability": 0.6}})
    with pytest.raises(config_lib.ConfigError, match=r"^config: env.command_zero_probability: must be in \[0, 1\]"):
        config_lib.from_dict({"env": {"command_zero_probability": -0.1}})
    evaluated = suite_lib.eval_config(config_lib.Config(env=cfg))
    assert evaluated.env.command_zero_probability == evaluated.env.command_edge_probability == 0.0


@pytest.mark.slow
def test_command_changes_move_by_up_to_the_jitter_and_nothing_else_does():
    """env.command_time_jitter_s: the first command starts at 0, each later change within +-jitter of its grid
    time k * command_resample_s, spread over the whole interval (so over every phase of the 0.35-s step
    clock); the commands and every other draw are those of the same key without jitter."""
    from hzd_mjx.evaluate import suite as suite_lib

    grid_cfg = config_lib.EnvConfig(command_resample_s=3.0, episode_steps=7500, physics_dt_s=0.002, control_dt_s=0.002)
    cfg = dataclasses.replace(grid_cfg, command_time_jitter_s=1.0)
    keys = jax.random.split(jax.random.PRNGKey(4), 1000)
    grid = jax.vmap(lambda k: episode_lib.sample_episode(k, grid_cfg))(keys)
    jittered = jax.vmap(lambda k: episode_lib.sample_episode(k, cfg))(keys)
    times, grid_times = np.asarray(jittered.command_t_s), np.asarray(grid.command_t_s)
    assert times.shape == grid_times.shape == (1000, 5)
    np.testing.assert_array_equal(times[:, 0], 0.0)
    offsets = times[:, 1:] - grid_times[:, 1:]
    assert np.all(np.abs(offsets) <= 1.0 + 1e-6) and offsets.min() < -0.9 and offsets.max() > 0.9
    assert np.all(np.diff(times, axis=1) > 0)
    step_phase = np.mod(times[:, 1:], 0.35) / 0.35
    assert np.histogram(step_phase, bins=7, range=(0, 1))[0].min() > 400  # every phase, about 571 a bin
    for field in ("command", "joint_noise_rad", "height_noise_m", "push_t_s", "push_force_N", "latency_steps", "noise_seed"):
        np.testing.assert_array_equal(np.asarray(getattr(jittered, field)), np.asarray(getattr(grid, field)), err_msg=field)
    # The commands in force follow the moved times.
    row = 7
    change = float(times[row, 1])
    np.testing.assert_array_equal(episode_lib.command_at(jax.tree.map(lambda x: x[row], jittered), change - 1e-3),
                                  jittered.command[row, 0])
    np.testing.assert_array_equal(episode_lib.command_at(jax.tree.map(lambda x: x[row], jittered), change + 1e-3),
                                  jittered.command[row, 1])
    with pytest.raises(config_lib.ConfigError, match=r"^config: env.command_time_jitter_s: must be >= 0 and below half"):
        config_lib.from_dict({"env": {"command_resample_s": 3.0, "command_time_jitter_s": 1.5}})
    with pytest.raises(config_lib.ConfigError, match=r"^config: env.command_time_jitter_s:"):
        config_lib.from_dict({"env": {"command_time_jitter_s": 0.5}})  # no resampling to jitter
    assert suite_lib.eval_config(config_lib.Config(env=cfg)).env.command_time_jitter_s == 0.0


PRESETS = sorted(path.stem for path in (pathlib.Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


def test_the_documented_presets_exist():
    assert {"smoke", "cpu", "gpu", "paper", "walk"} <= set(PRESETS)


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_loads_and_validates(preset):
    config = config_lib.load_config(preset)
    config.check()
    assert config.env.episode_steps % config.env.substeps == 0
    assert config.es.population_size % 2 == 0


def test_gpu_preset_is_the_recipe_on_mjx():
    """configs/gpu.yaml extends the recipe: its stages, gates, stop rule, physics, rewards and controller are the
    recipe's, so the two cannot drift apart; only the backend and the population differ."""
    gpu, recipe = (config_lib.to_dict(config_lib.load_config(name)) for name in ("gpu", "recipe"))
    assert gpu["train"].pop("backend") == "mjx" and recipe["train"].pop("backend") == "native"
    assert gpu["es"].pop("population_size") > recipe["es"].pop("population_size")
    assert gpu == recipe
    assert len(gpu["train"]["stages"]) >= 2 and gpu["train"]["stop_when"] == "paper_suite"


def test_a_preset_extends_another(tmp_path):
    (tmp_path / "base.yaml").write_text("es: {sigma: 0.05, learning_rate: 0.01}\nenv: {episode_steps: 4000}\n")
    (tmp_path / "middle.yaml").write_text("extends: base.yaml\nes: {sigma: 0.07}\n")
    (tmp_path / "top.yaml").write_text("extends: middle.yaml\nenv: {episode_steps: 6000}\n")
    config = config_lib.load_config(tmp_path / "top.yaml", ["es.learning_rate=0.03"])
    assert (config.es.sigma, config.es.learning_rate, config.env.episode_steps) == (0.07, 0.03, 6000)
    (tmp_path / "preset.yaml").write_text("extends: smoke\nes: {sigma: 0.09}\n")  # a preset name
    smoke = config_lib.load_config("smoke")
    extended = config_lib.load_config(tmp_path / "preset.yaml")
    assert extended.es.sigma == 0.09 and extended.env == smoke.env and extended.train == smoke.train


@pytest.mark.parametrize("text, message", [
    ("extends: loop.yaml\n", r"^config: .*loop\.yaml: extends: 'loop\.yaml' extends back to this file \(a cycle"),
    ("extends: 3\n", r"^config: .*loop\.yaml: extends: expected a preset name or a YAML path, got 3$"),
    ("extends: no_such_preset\n", r"^config: no such config file or preset: no_such_preset$"),
])
def test_a_bad_extends_is_one_line(tmp_path, text, message):
    (tmp_path / "loop.yaml").write_text(text)
    with pytest.raises(config_lib.ConfigError, match=message):
        config_lib.load_config(tmp_path / "loop.yaml")
