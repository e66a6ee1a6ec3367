"""The 12 -> 32x4 -> 45 policy, input normalisation, and the output map into bounds (Eqs. 9, 10)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.config import ConfigError, ControllerConfig, PolicyConfig, load_config
from hzd_mjx.hzd import params as params_lib
from hzd_mjx.hzd import symmetry
from hzd_mjx.robot import cassie, names


@pytest.fixture(scope="module")
def policy():
    return policy_lib.make_policy(PolicyConfig())


def test_sizes(policy):
    assert policy_lib.NUM_PARAMS == 5069
    assert policy.num_params == 5069
    assert policy.num_inputs == policy_lib.NUM_INPUTS == 12
    assert policy.num_outputs == policy_lib.NUM_OUTPUTS == 45
    assert params_lib.NUM_ALPHA_OUTPUTS == 32
    tree = policy.unravel(jnp.zeros(policy.num_params))
    assert sum(x.size for x in jax.tree.leaves(tree)) == 5069
    assert policy_lib.count_params((64, 16)) == 12 * 64 + 64 + 64 * 16 + 16 + 16 * 45 + 45
    assert policy_lib.make_policy(PolicyConfig(hidden_sizes=(64, 16))).num_params == policy_lib.count_params((64, 16))


def test_init_and_apply(policy):
    theta = policy.init(jax.random.key(0))
    assert theta.shape == (5069,) and theta.dtype == jnp.float32
    flat, _ = ravel_pytree(policy.unravel(theta))
    np.testing.assert_array_equal(flat, theta)
    obs = jax.random.uniform(jax.random.key(1), (12,), minval=-0.5, maxval=0.5)
    out = policy.apply(theta, obs)
    assert out.shape == (45,)
    # The small final layer starts every output near the middle of its bounds, but not constant.
    assert np.all(np.abs(out - 0.5) < 0.05)
    assert float(jnp.std(out)) > 0
    # Different keys, different networks.
    assert not np.allclose(policy.init(jax.random.key(2)), theta)


def test_apply_jits_and_vmaps_over_candidates(policy):
    thetas = jax.random.normal(jax.random.key(3), (64, policy.num_params))
    obs = jax.random.uniform(jax.random.key(4), (64, 12), minval=-0.5, maxval=0.5)
    out = jax.jit(jax.vmap(policy.apply))(thetas, obs)
    assert out.shape == (64, 45)
    assert np.all((out >= 0) & (out <= 1)) and np.all(np.isfinite(out))
    np.testing.assert_allclose(out[5], policy.apply(thetas[5], obs[5]), rtol=1e-5, atol=1e-6)


def test_apply_rejects_wrong_shapes(policy):
    with pytest.raises(ValueError, match="theta"):
        policy.apply(jnp.zeros(10), jnp.zeros(12))
    with pytest.raises(ValueError, match="12 inputs"):
        policy.apply(jnp.zeros(policy.num_params), jnp.zeros(11))


def test_normalise_maps_ranges_to_half_unit_interval():
    cfg = PolicyConfig()
    low, high = policy_lib.input_ranges(cfg)
    assert low.shape == (12,)
    np.testing.assert_allclose(policy_lib.normalise(cfg, jnp.asarray(low, jnp.float32)), -0.5, atol=1e-6)
    np.testing.assert_allclose(policy_lib.normalise(cfg, jnp.asarray(high, jnp.float32)), 0.5, atol=1e-6)
    np.testing.assert_allclose(policy_lib.normalise(cfg, jnp.asarray((low + high) / 2, jnp.float32)), 0.0, atol=1e-6)
    far = jnp.asarray(high + 10 * (high - low), jnp.float32)
    np.testing.assert_allclose(policy_lib.normalise(cfg, far), 0.5)
    np.testing.assert_allclose(policy_lib.normalise(cfg, -far), -0.5)
    # Worked value: desired vx = 0.25 m/s with the vx range [-1, 1.5] -> 1.25 / 2.5 - 0.5 = 0.
    raw = jnp.zeros(12).at[0].set(0.25).at[7].set(0.1)
    x = policy_lib.normalise(cfg, raw)
    assert float(x[0]) == pytest.approx(0.0, abs=1e-6)
    assert float(x[7]) == pytest.approx(0.1, abs=1e-6)  # pitch 0.1 rad in [-0.5, 0.5]


def test_decode_stays_inside_bounds():
    cfg = ControllerConfig()
    outputs = jax.random.uniform(jax.random.key(5), (1000, 45))
    decoded = jax.vmap(lambda o: params_lib.decode(o, cfg))(outputs)
    assert decoded.alpha_free.shape == (1000, 8, 4)
    bounds = np.asarray(cfg.alpha_bounds_rad)
    assert np.all(decoded.alpha_free >= bounds[None, :, None, 0] - 1e-6)
    assert np.all(decoded.alpha_free <= bounds[None, :, None, 1] + 1e-6)
    for name in ("kd", "kfp", "kt"):
        values, b = np.asarray(getattr(decoded, name)), np.asarray(getattr(cfg, f"{name}_bounds"))
        assert values.shape == (1000, len(b))
        assert np.all(values >= b[:, 0] - 1e-6) and np.all(values <= b[:, 1] + 1e-5), name
    # 0 -> low, 1 -> high, in the documented layout.
    low = params_lib.decode(jnp.zeros(45), cfg)
    high = params_lib.decode(jnp.ones(45), cfg)
    np.testing.assert_allclose(low.alpha_free[2], cfg.alpha_bounds_rad[2][0])  # stance hip pitch
    np.testing.assert_allclose(high.alpha_free[7], cfg.alpha_bounds_rad[7][1])  # swing knee
    np.testing.assert_allclose(low.kd, [b[0] for b in cfg.kd_bounds])
    np.testing.assert_allclose(high.kfp, [b[1] for b in cfg.kfp_bounds])
    np.testing.assert_allclose(high.kt, [b[1] for b in cfg.kt_bounds])
    mixed = params_lib.decode(jnp.zeros(45).at[33].set(1.0), cfg)  # output 33 = Kd of hip yaw
    assert float(mixed.kd[1]) == pytest.approx(cfg.kd_bounds[1][1])
    assert float(mixed.kd[0]) == pytest.approx(cfg.kd_bounds[0][0])
    with pytest.raises(ValueError, match="45"):
        params_lib.decode(jnp.zeros(44), cfg)


def test_bezier_bounds_lie_inside_the_joint_ranges_in_both_stances():
    """Eq. (10): q_min < alpha_min, alpha_max < q_max, for the right-stance roles and, mapped through T,
    for left stance. Uses the project's model for the ranges."""
    model = cassie.make_model("feet")
    ranges = np.array([model.jnt_range[names.joint_id(model, j)] for j in names.MOTOR_JOINTS])
    cfg = ControllerConfig()
    bounds = np.asarray(cfg.alpha_bounds_rad)
    for stance in (symmetry.LEFT, symmetry.RIGHT):
        for corner in range(2**8):
            pick = np.array([(corner >> i) & 1 for i in range(8)])
            role = bounds[np.arange(8), pick]
            q = np.asarray(symmetry.role_to_joints(jnp.asarray(role), jnp.asarray(stance), jnp.zeros(2)))
            driven = [i for i in range(10) if i not in (4, 9)]
            assert np.all(q[driven] > ranges[driven, 0]), (stance, role)
            assert np.all(q[driven] < ranges[driven, 1]), (stance, role)


def test_bad_config_values_name_the_key():
    with pytest.raises(ConfigError, match=r"controller\.kd_bounds\[1\]"):
        ControllerConfig(kd_bounds=((1.0, 2.0), (3.0, 1.0), (1.0, 2.0), (1.0, 2.0), (1.0, 2.0))).check()
    with pytest.raises(ConfigError, match=r"controller\.kfp_bounds\[0\]"):
        ControllerConfig(kfp_bounds=((-1.0, 0.5), (0.0, 0.3), (0.0, 0.5), (0.0, 0.3))).check()
    with pytest.raises(ConfigError, match=r"controller\.alpha_bounds_rad"):
        ControllerConfig(alpha_bounds_rad=((0.0, 1.0),)).check()
    with pytest.raises(ConfigError, match=r"controller\.kp"):
        load_config(overrides=["controller.kp=[400, 400]"])
    with pytest.raises(ConfigError, match=r"controller\.step_time_s"):
        load_config(overrides=["controller.step_time_s=0"])
    with pytest.raises(ConfigError, match=r"policy\.pitch_range_rad"):
        load_config(overrides=["policy.pitch_range_rad=[0.5, 0.5]"])
    with pytest.raises(ConfigError, match=r"policy\.hidden_sizes"):
        PolicyConfig(hidden_sizes=(32, 0)).check()
    with pytest.raises(ConfigError, match=r"policy\.final_layer_scale"):
        policy_lib.make_policy(dataclasses.replace(PolicyConfig(), final_layer_scale=0.0))
    cfg = load_config(overrides=["controller.kt_bounds=[[0, 1], [0, 2], [0, 3], [0, 4]]", "controller.touchdown_swap=true"])
    assert cfg.controller.kt_bounds == ((0.0, 1.0), (0.0, 2.0), (0.0, 3.0), (0.0, 4.0))
    assert cfg.controller.touchdown_swap is True
