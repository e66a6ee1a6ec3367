"""OpenAI-ES: shaping worked values, the sign of the update, pairing, decay, the fused and split paths, learning."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from hzd_mjx import es
from hzd_mjx.config import ConfigError, ESConfig


def make(population_size=8, num_params=5, **overrides):
    return es.make_es(ESConfig(population_size=population_size, **overrides), num_params)


def sphere_evaluate(target):
    """Jittable toy evaluator: fitness = -||x - target||^2 plus a key-dependent offset shared by a pair."""

    def evaluate(keys, population):
        offset = jax.vmap(lambda k: jax.random.uniform(k))(keys)
        fitness = -jnp.sum((population - target) ** 2, axis=1) + 0.01 * offset
        return fitness, {"offset_mean": jnp.mean(offset)}

    return evaluate


def sphere_evaluate_numpy(target):
    """The same fitness on the host, from numpy arrays (stands in for the native MuJoCo backend)."""

    def evaluate(keys, population):
        keys, population = np.asarray(keys), np.asarray(population)
        offset = np.asarray(jax.vmap(lambda k: jax.random.uniform(k))(keys))
        fitness = -np.sum((population - np.asarray(target)) ** 2, axis=1) + 0.01 * offset
        return fitness.astype(np.float32), {"offset_mean": offset.mean()}

    return evaluate


# --- shaping ------------------------------------------------------------------------------------


def test_centered_ranks_worked_values():
    np.testing.assert_allclose(es.centered_ranks(jnp.array([3.0, -1.0, 10.0, 0.0])), [1 / 6, -0.5, 0.5, -1 / 6], atol=1e-7)
    # Scale-free: any monotone transform gives the same ranks.
    np.testing.assert_allclose(es.centered_ranks(jnp.array([3.0, -1.0, 10.0, 0.0]) ** 3 * 100), [1 / 6, -0.5, 0.5, -1 / 6], atol=1e-7)
    # NaN is the worst; ties are broken by position.
    np.testing.assert_allclose(es.centered_ranks(jnp.array([1.0, jnp.nan, 2.0])), [0.0, -0.5, 0.5], atol=1e-7)
    np.testing.assert_allclose(es.centered_ranks(jnp.array([7.0, 7.0])), [-0.5, 0.5], atol=1e-7)
    with pytest.raises(ValueError, match="N >= 2"):
        es.centered_ranks(jnp.array([1.0]))


def test_fitness_from_returns_and_loss_weights():
    np.testing.assert_allclose(es.fitness_from_returns(jnp.array([[1.0, 3.0], [-2.0, 0.0], [5.0, 5.0]])), [2.0, -1.0, 5.0])
    fitness = es.fitness_from_returns(jnp.array([1.0, jnp.nan, jnp.inf, -jnp.inf]))
    np.testing.assert_array_equal(fitness, [1.0, -np.inf, -np.inf, -np.inf])
    with pytest.raises(ValueError, match=r"\(N,\) or \(N, E\)"):
        es.fitness_from_returns(jnp.zeros((2, 2, 2)))
    # The loss weights are the negated ranks: the fittest member gets the most negative weight.
    np.testing.assert_allclose(es.loss_weights(jnp.array([0.0, 10.0, 5.0])), [0.5, -0.5, 0.0], atol=1e-7)


def test_tell_worked_step_moves_towards_fitter_member():
    # N = 2, mean 0, sigma 1: members +e and -e, the +e member fitter. Ranks (+0.5, -0.5), loss
    # weights (-0.5, +0.5), g = (-0.5 e + 0.5 (-e)) / (2 * 1) = -e / 2; Adam's first step is
    # -lr * g / |g| (bias-corrected, eps negligible) = +lr * sign(e); weight decay of a zero mean is 0.
    strategy, params = make(population_size=2, num_params=3, sigma=1.0, learning_rate=0.1, weight_decay=0.5)
    state = strategy.init(jnp.zeros(3), params)
    e = jnp.array([0.3, -2.0, 1.0])
    state, metrics = strategy.tell(jnp.stack([e, -e]), jnp.array([1.0, 0.0]), state, params)
    np.testing.assert_allclose(state.mean, 0.1 * np.sign(e), rtol=1e-5)
    np.testing.assert_allclose(metrics["grad_norm"], np.linalg.norm(e) / 2, rtol=1e-6)
    np.testing.assert_array_equal(state.best_member, e)
    assert float(state.best_fitness) == 1.0 and int(state.generation) == 1


def test_weight_decay_is_decoupled():
    # Members mean +- 1 with the + member fitter: g = -0.5 per coordinate, Adam's first step +lr;
    # AdamW then subtracts lr * wd * mean outside Adam's normalisation. (Coupled L2 would add
    # wd * mean = +1 to coordinate 0's gradient before Adam, flipping that step's sign.)
    strategy, params = make(population_size=2, num_params=2, sigma=1.0, learning_rate=0.1, weight_decay=0.5)
    mean = jnp.array([2.0, -4.0])
    state = strategy.init(mean, params)
    state, _ = strategy.tell(jnp.stack([mean + 1, mean - 1]), jnp.array([1.0, 0.0]), state, params)
    np.testing.assert_allclose(state.mean, [2.0 + 0.1 - 0.1, -4.0 + 0.1 + 0.2], rtol=1e-5)


def test_noise_scale_multiplies_sigma_per_parameter():
    # ask: member offsets of parameter j are sigma * scale_j * eps_j for the same eps as without a scale.
    # tell: g_j = (1 / (N sigma_j)) sum_i w_i eps_ij with sigma_j = sigma * scale_j; N = 2, the + member
    # fitter, so g = -eps / (2 sigma_j) (the worked step above, per coordinate).
    scale = jnp.array([1.0, 10.0, 0.5])
    strategy, plain = es.make_es(ESConfig(population_size=2, sigma=0.2, learning_rate=0.1), 3)
    _, scaled = es.make_es(ESConfig(population_size=2, sigma=0.2, learning_rate=0.1), 3, noise_scale=scale)
    state = strategy.init(jnp.zeros(3), plain)
    base, _ = strategy.ask(jax.random.key(3), state, plain)
    wide, _ = strategy.ask(jax.random.key(3), state, scaled)
    np.testing.assert_allclose(wide, base * scale, rtol=1e-6)
    _, metrics = strategy.tell(wide, jnp.array([1.0, 0.0]), strategy.init(jnp.zeros(3), scaled), scaled)
    eps = np.asarray(base[0]) / 0.2
    np.testing.assert_allclose(metrics["grad_norm"], np.linalg.norm(eps / (2 * 0.2 * np.asarray(scale))), rtol=1e-5)
    with pytest.raises(ValueError, match="noise_scale must have shape"):
        es.make_es(ESConfig(population_size=2), 3, noise_scale=jnp.ones(4))


def test_policy_noise_scale_marks_the_final_biases():
    from hzd_mjx.config import PolicyConfig
    from hzd_mjx.hzd.policy import make_policy

    policy = make_policy(PolicyConfig())
    tree = policy.unravel(jnp.asarray(policy.noise_scale(7.0)))
    last = f"Dense_{len(PolicyConfig().hidden_sizes)}"
    for layer, values in tree["params"].items():
        expected_bias = 7.0 if layer == last else 1.0
        np.testing.assert_array_equal(values["bias"], expected_bias)
        np.testing.assert_array_equal(values["kernel"], 1.0)
    with pytest.raises(ConfigError, match="es.output_bias_sigma_scale"):
        ESConfig(output_bias_sigma_scale=0.0).check()


def test_ask_is_antithetic_and_sigma_lr_decay_to_minimum():
    strategy, params = make(population_size=6, num_params=4, sigma=0.5, sigma_decay=0.5, sigma_min=0.1, learning_rate=0.2,
                            learning_rate_decay=0.5, learning_rate_min=0.04)
    state = strategy.init(jnp.arange(4.0), params)
    population, same = strategy.ask(jax.random.key(1), state, params)
    assert same is state
    offsets = np.asarray(population - state.mean)
    np.testing.assert_allclose(offsets[:3], -offsets[3:], atol=1e-6)
    assert np.all(np.abs(offsets[:3]) > 0) and np.unique(offsets[:3], axis=0).shape[0] == 3
    sigmas, rates = [], []
    for _ in range(4):
        population, state = strategy.ask(jax.random.key(2), state, params)
        state, metrics = strategy.tell(population, jnp.arange(6.0), state, params)
        sigmas.append(float(metrics["sigma"]))
        rates.append(float(metrics["learning_rate"]))
    np.testing.assert_allclose(sigmas, [0.5, 0.25, 0.125, 0.1], rtol=1e-6)
    np.testing.assert_allclose(rates, [0.2, 0.1, 0.05, 0.04], rtol=1e-6)


def test_a_decaying_schedule_reaches_its_end_value_and_stays():
    schedule = es.make_schedule(0.5, 0.5, 0.1)
    np.testing.assert_allclose(schedule(jnp.arange(8)), [0.5, 0.25, 0.125, 0.1, 0.1, 0.1, 0.1, 0.1], rtol=1e-6)
    np.testing.assert_array_equal(es.make_schedule(0.02, 1.0, 0.001)(jnp.arange(3)), np.float32(0.02))  # constant: bit for bit
    strategy, params = make(population_size=4, num_params=3, sigma=0.3, sigma_decay=0.9, sigma_min=0.2, learning_rate=0.1,
                            learning_rate_decay=0.5, learning_rate_min=0.01)
    state = strategy.init(jnp.zeros(3), params)
    sigmas, rates = [], []
    for generation in range(12):
        population, state = strategy.ask(jax.random.key(generation), state, params)
        state, metrics = strategy.tell(population, jnp.arange(4.0), state, params)
        sigmas.append(float(metrics["sigma"]))
        rates.append(float(metrics["learning_rate"]))
    np.testing.assert_allclose(sigmas[:5], [0.3, 0.27, 0.243, 0.2187, 0.2], rtol=1e-5)
    np.testing.assert_allclose(rates[:5], [0.1, 0.05, 0.025, 0.0125, 0.01], rtol=1e-5)
    assert sigmas[4:] == [sigmas[4]] * 8 and rates[4:] == [rates[4]] * 8
    assert int(state.sigma_count) == 12 and float(strategy.sigma(state)) == sigmas[-1]
    restarted = strategy.restart(state, sigma=True)
    assert float(strategy.sigma(restarted)) == np.float32(0.3) and int(restarted.learning_rate_count) == 12


def test_the_update_is_optax_adamw_on_the_es_gradient():
    # The ES gradient g = (1 / (N sigma)) sum_i w_i eps_i fed to optax.adamw with the same schedule and
    # constants gives the same means, step by step.
    num_params, n = 5, 6
    strategy, params = make(population_size=n, num_params=num_params, sigma=0.1, learning_rate=0.05,
                            learning_rate_decay=0.8, learning_rate_min=0.02, weight_decay=0.3)
    reference = optax.adamw(es.make_schedule(0.05, 0.8, 0.02), b1=0.9, b2=0.999, eps=1e-8, weight_decay=0.3)
    mean = jnp.linspace(-1.0, 1.0, num_params)
    state, opt_state = strategy.init(mean, params), reference.init(mean)
    for generation in range(4):
        population, state = strategy.ask(jax.random.key(generation), state, params)
        fitness = -jnp.sum(population**2, axis=1)
        eps = (population - mean) / 0.1
        grad = es.loss_weights(fitness) @ eps / (n * 0.1)
        updates, opt_state = reference.update(grad, opt_state, mean)
        mean = optax.apply_updates(mean, updates)
        state, _ = strategy.tell(population, fitness, state, params)
        np.testing.assert_allclose(state.mean, mean, rtol=1e-6, atol=1e-7)


def test_member_keys_pairs_share_and_generations_differ():
    keys = es.member_keys(jax.random.PRNGKey(3), 8)
    assert keys.shape == (8, 2) and keys.dtype == jnp.uint32
    np.testing.assert_array_equal(keys[:4], keys[4:])
    assert np.unique(np.asarray(keys[:4]), axis=0).shape[0] == 4
    key_a, key_b = jax.random.split(jax.random.PRNGKey(3))
    assert not np.any(np.all(np.asarray(es.member_keys(key_a, 8)) == np.asarray(es.member_keys(key_b, 8)), axis=1))
    np.testing.assert_array_equal(es.member_keys(jax.random.key(3), 8), keys)  # typed keys give the same data
    with pytest.raises(ValueError, match="even"):
        es.member_keys(jax.random.PRNGKey(0), 7)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="es.sigma"):
        make(sigma=0.0)
    with pytest.raises(ConfigError, match="es.population_size"):
        make(population_size=7)
    strategy, params = make(num_params=5)
    with pytest.raises(ValueError, match=r"\(5,\)"):
        strategy.init(jnp.zeros(4), params)


def test_nonfinite_fitness_ranks_last_and_keeps_mean_finite():
    strategy, params = make(population_size=4, num_params=3)
    state = strategy.init(jnp.ones(3), params)
    population, state = strategy.ask(jax.random.key(0), state, params)
    state, metrics = strategy.tell(population, jnp.array([1.0, jnp.nan, 2.0, -jnp.inf]), state, params)
    assert np.all(np.isfinite(state.mean)) and int(metrics["num_nonfinite"]) == 2
    np.testing.assert_allclose(metrics["fitness_mean"], 1.5)
    np.testing.assert_array_equal(state.best_member, population[2])


# --- the fused and the split paths ---------------------------------------------------------------


def test_fused_generation_equals_host_ask_tell_and_split_and_scan():
    num_params, num_generations = 6, 3
    strategy, params = make(population_size=8, num_params=num_params, sigma=0.1, learning_rate=0.05)
    target = jnp.linspace(-1.0, 1.0, num_params)
    state0 = strategy.init(jnp.zeros(num_params), params)
    keys = jax.random.split(jax.random.key(7), num_generations)

    generation = es.make_generation_fn(strategy, sphere_evaluate(target))
    fused = state0
    for key in keys:
        fused, metrics = generation(key, fused, params)
    assert set(metrics) >= {"fitness_mean", "best_fitness", "sigma", "grad_norm", "eval"}

    ask_fn, tell_fn = es.make_ask_tell_fns(strategy)
    host_evaluate = sphere_evaluate_numpy(target)
    host = state0
    for key in keys:
        member_keys, population, host = ask_fn(key, host, params)
        fitness, _ = host_evaluate(member_keys, population)
        host, _ = tell_fn(population, fitness, host, params)

    split_generation = es.make_split_generation_fn(strategy, host_evaluate, jit_evaluate=False)
    split = state0
    for key in keys:
        split, _ = split_generation(key, split, params)

    scanned, stacked = es.make_multi_generation_fn(strategy, sphere_evaluate(target), num_generations)(jax.random.key(7), state0, params)
    assert stacked["fitness_mean"].shape == (num_generations,)

    assert int(fused.generation) == num_generations
    assert not np.allclose(fused.mean, state0.mean)
    for other in (host, split, scanned):
        for a, b in zip(jax.tree.leaves(fused), jax.tree.leaves(other)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_es_learns_sphere_in_500_dims():
    num_params = 500
    strategy, params = make(population_size=100, num_params=num_params, sigma=0.05, learning_rate=0.05, learning_rate_decay=0.99,
                            learning_rate_min=0.002, weight_decay=0.0)
    target = jax.random.uniform(jax.random.key(11), (num_params,), minval=-1.0, maxval=1.0)
    state = strategy.init(jnp.zeros(num_params), params)
    run = es.make_multi_generation_fn(strategy, sphere_evaluate(target), 100)
    start = time.perf_counter()
    initial = float(jnp.sum(target**2))
    for key in jax.random.split(jax.random.key(0), 4):
        state, metrics = run(key, state, params)
    distance = float(jnp.sum((state.mean - target) ** 2))
    print(f"ES sphere: ||x - x*||^2 {initial:.1f} -> {distance:.3f} in 400 generations, {time.perf_counter() - start:.1f} s")
    assert distance < 0.01 * initial
    assert float(metrics["fitness_mean"][-1]) > float(metrics["fitness_mean"][0])
