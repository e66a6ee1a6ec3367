"""Both physics backends on the same task: cross-check, common random numbers, NaN safety, 64 members agreeing."""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.backends import make_backend, resolve_backend
from hzd_mjx.backends.mjx import MjxBackend
from hzd_mjx.backends.native_reference import ReferenceBackend
from hzd_mjx.task import core

NUM_SMALL = 4
HALF_SECOND_TICKS = 500


@pytest.fixture(scope="module")
def config():
    return config_lib.load_config(None, ["env.episode_steps=2000"])  # 1 s at 0.5 ms


@pytest.fixture(scope="module")
def mjx_backend(config):
    return MjxBackend(config)


@pytest.fixture(scope="module")
def thetas(mjx_backend):
    policy = mjx_backend.task.policy
    return jnp.stack([policy.init(jax.random.PRNGKey(i)) for i in range(NUM_SMALL)])


@pytest.fixture(scope="module")
def keys():
    keys = jax.random.split(jax.random.PRNGKey(42), NUM_SMALL)
    return keys.at[1].set(keys[0])  # rollouts 0 and 1: the same key, as an antithetic pair


@pytest.fixture(scope="module")
def episodes(mjx_backend, keys):
    return jax.vmap(mjx_backend.task.sample_episode)(keys)


@pytest.fixture(scope="module")
def mjx_clean(mjx_backend, thetas, episodes):
    results, path = mjx_backend.record_fn(thetas, episodes, HALF_SECOND_TICKS)
    return jax.tree.map(np.asarray, results), np.asarray(path)


def _native_rollout(config, thetas, episodes, inject=None):
    backend = ReferenceBackend(config, NUM_SMALL, 1)
    path = []

    def recorder(tick, time_s, batch, carry):
        path.append(batch.bind("qpos")[:, :3].copy())

    result = backend.rollout(np.asarray(thetas), episodes, HALF_SECOND_TICKS, recorder=recorder, inject=inject)
    return result, np.stack(path, axis=1), backend


@pytest.mark.slow
def test_mjx_float32_and_native_float64_agree_for_half_a_second(config, thetas, episodes, mjx_clean):
    _, mjx_path = mjx_clean
    native_result, native_path, _ = _native_rollout(config, thetas, episodes)
    alive = np.asarray(native_result.length_steps) >= HALF_SECOND_TICKS * config.env.substeps
    assert alive.any(), "no rollout lasted 0.5 s: the cross-check would compare nothing"
    ticks = min(mjx_path.shape[1], native_path.shape[1])
    error = np.abs(mjx_path[:, :ticks] - native_path[:, :ticks]).max(axis=(1, 2))
    assert np.all(error[alive] < 0.005), error


@pytest.mark.slow
def test_same_key_same_start_command_and_pushes_on_both_backends(config, mjx_backend, thetas, keys, episodes):
    # Both members of the pair got identical schedules...
    jax.tree.map(lambda x: np.testing.assert_array_equal(x[0], x[1]), episodes)
    # ...and the same initial state on MJX and on native MuJoCo.
    mjx_qpos = np.stack([np.asarray(mjx_backend.initial_data(jax.tree.map(lambda x: x[i], episodes)).qpos)
                         for i in range(NUM_SMALL)])
    native = ReferenceBackend(config, NUM_SMALL, 1)
    native.reset(native.initial_qpos(episodes))
    np.testing.assert_allclose(native.batch.bind("qpos"), mjx_qpos, atol=1e-6)
    np.testing.assert_array_equal(mjx_qpos[0], mjx_qpos[1])
    assert not np.array_equal(mjx_qpos[0], mjx_qpos[2])
    # Keys from the native evaluate path give the same episodes.
    np.testing.assert_array_equal(np.asarray(native.episodes(keys).command), np.asarray(episodes.command))


@pytest.mark.slow
def test_nan_in_one_native_simulation_is_a_fall_with_the_worst_return(config, thetas, episodes):
    clean, _, _ = _native_rollout(config, thetas, episodes)

    def inject(tick, backend):
        if tick == 50:
            backend.batch.bind("qvel")[2, 7] = np.nan

    with pytest.warns(RuntimeWarning, match="diverged"):
        corrupted, _, backend = _native_rollout(config, thetas, episodes, inject)
    assert bool(corrupted.diverged[2]) and corrupted.total_return[2] == core.WORST_RETURN
    assert corrupted.length_steps[2] <= 50 * config.env.substeps
    others = [0, 1, 3]
    np.testing.assert_array_equal(corrupted.total_return[others], clean.total_return[others])
    assert not corrupted.diverged[others].any()
    for leaf in jax.tree.leaves(corrupted):
        assert np.all(np.isfinite(leaf))
    assert backend.num_diverged == 1


@pytest.mark.slow
def test_nan_in_one_mjx_rollout_is_a_fall_with_the_worst_return(mjx_backend, thetas, episodes, mjx_clean):
    clean, _ = mjx_clean
    poisoned = episodes.replace(height_noise_m=episodes.height_noise_m.at[3].set(jnp.nan))
    results, _ = mjx_backend.record_fn(thetas, poisoned, HALF_SECOND_TICKS)
    results = jax.tree.map(np.asarray, results)
    assert results.diverged[3] and results.total_return[3] == core.WORST_RETURN
    np.testing.assert_allclose(results.total_return[:3], clean.total_return[:3], rtol=1e-6)
    for leaf in jax.tree.leaves(results):
        assert np.all(np.isfinite(leaf))


def test_auto_backend_is_native_on_cpu():
    assert resolve_backend("auto") == "native"


# MJX (float32) against native (float64) on the recipe's training model (500 Hz, feet contacts), over an ES
# population of 64 around a fresh initialisation (batch 64: jax 0.10.2 deadlocked a vmapped mjx.step of Cassie
# from batch 32 on CPUs): 1.6-s episodes, in which some of these members fall. Each member's return must agree
# within RETURN_RTOL and each member must fall on both backends or on neither. Why 5 %: the two backends
# integrate the same model in different precisions, so their states part slowly (0.5 s: < 5 mm, the test above)
# and a fall comes a few ticks earlier or later; over 64 such members at 5 s, benchmarks/backend_agreement.py
# measured a median relative return difference of 0.06 % and a largest of 3.1 % (benchmarks/RESULTS.md, "MJX
# against native"). A real bug on either side (a wrong contact, gain, sign or rate) moves returns by far more
# than that, or changes who falls.
RETURN_RTOL = 0.05
AGREEMENT_MEMBERS = 64
AGREEMENT_TICKS = 800  # 1.6 s at 2 ms


@pytest.fixture(scope="module")
def recipe_population():
    """(config, native result, MJX result) of one population on the recipe's first stage, both as numpy."""
    from hzd_mjx import es
    from hzd_mjx.hzd.policy import make_policy

    config = config_lib.stage_config(config_lib.load_config("recipe"), 0)
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, episode_steps=AGREEMENT_TICKS),
                                 es=dataclasses.replace(config.es, population_size=AGREEMENT_MEMBERS))
    policy = make_policy(config.policy)
    strategy, params = es.make_policy_es(config.es, policy)
    state = strategy.init(policy.init(jax.random.PRNGKey(0)), params)
    keys, population, _ = es.ask_generation(strategy, jax.random.PRNGKey(1), state, params)
    population = np.asarray(population)
    native = make_backend(config, "native", num_envs=AGREEMENT_MEMBERS).evaluate(population, keys)
    mjx = make_backend(config, "mjx").evaluate(population, keys)
    return config, *(jax.tree.map(np.asarray, r) for r in (native, mjx))


@pytest.mark.slow
def test_64_rollouts_on_both_backends_are_well_formed(recipe_population):
    config, *results = recipe_population
    for result in results:
        assert result.total_return.shape == (AGREEMENT_MEMBERS,) and result.terms.shape[0] == AGREEMENT_MEMBERS
        assert np.all(np.isfinite(result.total_return))
        assert np.all((result.length_steps > 0) & (result.length_steps <= config.env.episode_steps))


@pytest.mark.slow
def test_mjx_and_native_agree_on_the_recipes_training_episodes(recipe_population):
    config, native, mjx = recipe_population
    fell_native, fell_mjx = (r.length_steps < config.env.episode_steps for r in (native, mjx))
    assert fell_native.any() and not fell_native.all(), "the episodes should end some members, not all"
    np.testing.assert_array_equal(fell_mjx, fell_native)
    np.testing.assert_allclose(mjx.total_return, native.total_return, rtol=RETURN_RTOL)
    assert not native.diverged.any() and not mjx.diverged.any()


@pytest.mark.slow
def test_importing_mjx_prints_nothing():
    """MJX's optional Warp backend prints "Failed to import warp" where Warp is absent; hzd_mjx.mjx_import keeps
    that notice out of every run's output."""
    import subprocess
    import sys

    code = "import hzd_mjx.backends.mjx, hzd_mjx.task.brax_env"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "Failed to import" not in done.stdout + done.stderr
