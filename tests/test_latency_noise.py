"""Control latency and observation noise (issue 28, `env.randomize.latency_s` and `obs_noise_scale`): the config,
the per-episode draws, the noise's twins (the same numbers to the bit), the noise in the policy's inputs, a tick
with noise on both twins, and the latency in the controls the compiled rollouts apply (against a reference loop
that sets the controls at every physics step)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.backends import native_rows
from hzd_mjx.backends.native import NativeBackend
from hzd_mjx.backends.native_reference import ReferenceBackend
from hzd_mjx.config import ConfigError
from hzd_mjx.hzd import controller as jcontroller
from hzd_mjx.hzd import symmetry
from hzd_mjx.hzd.policy import INPUT_NOISE_STD, MIRROR_SIGNS, input_ranges
from hzd_mjx.kernel import latency as klatency
from hzd_mjx.kernel import noise as knoise
from hzd_mjx.kernel.core import Sim
from hzd_mjx.kernel.state import F, I
from hzd_mjx.task import episode as episode_lib
from hzd_mjx.task import core as task_core
from hzd_mjx.task import latency, noise
from hzd_mjx.types import RobotState

NOISE = ["env.randomize.obs_noise_scale=[1, 1]"]
LATENCY_STEPS = 3  # the smoke preset: 1 ms physics, 2 physics steps per tick: one tick and a half late
LATENCY = [f"env.randomize.latency_s=[{LATENCY_STEPS * 0.001}, {LATENCY_STEPS * 0.001}]"]


def _theta(config) -> np.ndarray:
    from hzd_mjx.hzd.policy import make_policy

    return np.asarray(make_policy(config.policy).init(jax.random.PRNGKey(0)))


# ---------------------------------------------------------------------------------------------
# Config and draws.


def test_which_backends_take_latency_and_noise():
    config = config_lib.load_config("smoke", [*LATENCY, *NOISE])
    assert config.env.randomize.enabled and not config.env.randomize.models_enabled
    config_lib.load_config("smoke", [*LATENCY, *NOISE, "train.backend=mjx"])  # the MJX backend does both
    with pytest.raises(ConfigError, match="env.randomize.latency_s"):  # the JAX reference steps whole ticks
        ReferenceBackend(config_lib.load_config("smoke", LATENCY), 1, 1)


@pytest.mark.slow
def test_the_draws_come_from_the_episode_key_and_leave_the_others():
    plain = config_lib.load_config("smoke").env
    drawn = config_lib.load_config("smoke", ["env.randomize.latency_s=[0, 0.004]",
                                             "env.randomize.obs_noise_scale=[0.5, 2]"]).env
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    off = jax.vmap(lambda k: episode_lib.sample_episode(k, plain))(keys)
    on = jax.vmap(lambda k: episode_lib.sample_episode(k, drawn))(keys)
    for name in ("joint_noise_rad", "height_noise_m", "command", "push_t_s", "push_force_N"):
        np.testing.assert_array_equal(getattr(on, name), getattr(off, name), err_msg=name)
    assert not np.any(off.latency_steps) and not np.any(off.obs_noise_scale)
    assert set(np.asarray(on.latency_steps).tolist()) == {0, 1, 2, 3, 4}  # whole physics steps of 1 ms
    assert np.all((np.asarray(on.obs_noise_scale) >= 0.5) & (np.asarray(on.obs_noise_scale) <= 2.0))
    assert on.noise_seed.dtype == jnp.uint32 and len(set(np.asarray(on.noise_seed).tolist())) == 64
    again = episode_lib.sample_episode(keys[5], drawn)
    assert int(again.latency_steps) == int(on.latency_steps[5]) and int(again.noise_seed) == int(on.noise_seed[5])


# ---------------------------------------------------------------------------------------------
# The twins.


def test_the_noise_twins_draw_the_same_numbers():
    rng = np.random.default_rng(0)
    for seed, tick, scale in [(0, 0, 1.0), (2**32 - 1, 9999, 0.5), *zip(rng.integers(0, 2**32, 20),
                                                                         rng.integers(0, 10**6, 20), rng.uniform(0, 3, 20))]:
        scale = float(np.float32(scale))
        expected = np.asarray(noise.input_noise(jnp.uint32(seed), jnp.int32(tick), scale))
        got = np.zeros(12)
        knoise.input_noise(float(seed), int(tick), scale, got)
        np.testing.assert_array_equal(got, expected.astype(np.float64), err_msg=f"{seed}, {tick}")
        assert np.all(expected[:2] == 0.0)  # the commands are exact


def test_the_noise_is_standard_and_independent():
    counters = jnp.arange(200_000, dtype=jnp.uint32)
    z = np.asarray(noise.gauss(jnp.uint32(12345), counters), np.float64)
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs(np.corrcoef(z[:-1], z[1:])[0, 1]) < 0.01 and np.abs(z).max() <= 2 * np.sqrt(3)
    other = np.asarray(noise.gauss(jnp.uint32(12346), counters), np.float64)
    assert abs(np.corrcoef(z, other)[0, 1]) < 0.01


@pytest.mark.slow
def test_the_latency_twins_agree():
    rng = np.random.default_rng(1)
    servo_ids = np.arange(30, dtype=np.int64).reshape(3, 10)
    history = rng.normal(size=(latency.HISTORY, 3, 10))
    for steps in range(-1, 8):
        assert klatency.split(steps, 2) == tuple(int(x) for x in latency.split(steps, 2))
    ctrl = rng.normal(size=30)
    expected = np.asarray(latency.record(jnp.asarray(history), jnp.asarray(ctrl.reshape(3, 10))))
    klatency.record(servo_ids, ctrl, history)
    np.testing.assert_allclose(history, expected, rtol=1e-6)
    early, late, r = latency.applied(jnp.asarray(history), 3, 2)  # 3 steps: 1 step of 2 ticks ago, then 1 of 1
    out = np.zeros(30)
    klatency.apply(servo_ids, history, 2, out)
    np.testing.assert_allclose(out.reshape(3, 10), early, rtol=1e-6)
    klatency.apply(servo_ids, history, 1, out)
    np.testing.assert_allclose(out.reshape(3, 10), late, rtol=1e-6)
    assert int(r) == 1


def test_the_noise_reaches_the_policy_inputs():
    """The normalised inputs with noise minus without: the noise over each input's range, mirrored in left stance."""
    config = config_lib.load_config("smoke", [*NOISE, "policy.mirror_observation=true"])
    robot = RobotState(time_s=jnp.float32(0.2), pelvis_pos=jnp.array([0.0, 0.0, 0.95]), pelvis_quat=jnp.array([1.0, 0, 0, 0]),
                       pelvis_linvel=jnp.array([0.1, 0.02, 0.0]), pelvis_angvel=jnp.array([0.01, -0.02, 0.03]),
                       joint_q=jnp.zeros(14), joint_dq=jnp.zeros(14), foot_pos=jnp.zeros((2, 3)), com_pos=jnp.zeros(3))
    command = jnp.array([0.3, 0.0, 0.0])
    state = jcontroller.init_state(config.controller, robot, command)
    value = noise.input_noise(jnp.uint32(77), 100, 1.0)
    low, high = input_ranges(config.policy)
    for stance, signs in ((symmetry.RIGHT, np.ones(12)), (symmetry.LEFT, MIRROR_SIGNS)):
        s = state.replace(stance=jnp.asarray(stance, state.stance.dtype))
        delta = (jcontroller.observation(config.policy, s, robot, command, value)
                 - jcontroller.observation(config.policy, s, robot, command))
        np.testing.assert_allclose(np.asarray(delta) * (high - low), np.asarray(value) * signs, rtol=1e-3, atol=1e-6)
    assert np.count_nonzero(np.asarray(value)) == 10 and np.all(np.abs(value) <= 2 * np.sqrt(3) * INPUT_NOISE_STD + 1e-7)
    task_noise = task_core.make_task(config, backend_index().layout).input_noise(
        episode_lib.sample_episode(jax.random.PRNGKey(0), config.env), robot)
    episode = episode_lib.sample_episode(jax.random.PRNGKey(0), config.env)
    np.testing.assert_array_equal(task_noise, noise.input_noise(episode.noise_seed, 100, 1.0))  # tick 100 at 0.2 s


def backend_index():
    from hzd_mjx.backends import common

    return common.ModelIndex.of(common.make_training_model(config_lib.load_config("smoke")))


# ---------------------------------------------------------------------------------------------
# Whole ticks and rollouts (the numba kernel compiles once for the module).


@pytest.fixture(scope="module")
def noisy():
    config = config_lib.load_config("smoke", [*NOISE, "env.episode_steps=200"])
    reference = ReferenceBackend(config, 2, 1)
    return config, reference, NativeBackend(config, 2, 1, model=reference.model)


@pytest.mark.slow
def test_a_noisy_tick_agrees_on_both_twins_and_differs_from_a_quiet_one(noisy):
    config, ref, numba_backend = noisy
    thetas = np.tile(_theta(config), (2, 1))
    episodes = ref.episodes(jax.random.split(jax.random.PRNGKey(2), 2))
    quiet = episodes.replace(obs_noise_scale=jnp.zeros(2))
    ref.reset(ref.initial_qpos(episodes))
    carry, layers = ref.initial_carry(thetas, episodes), ref.layers(thetas)
    ctrl, xfrc = np.zeros((2, ref.model.nu)), np.zeros((2, ref.model.nbody, 6))
    expected_time = 0.0
    for tick in range(30):
        site_xpos, subtree_com = ref.kinematics()
        outputs = {}
        for name, eps in (("noisy", episodes), ("quiet", quiet)):
            state = numba_backend.kernel.start(thetas, carry, eps)
            numba_backend.kernel.tick(state, tick, expected_time, Sim(ref.qpos, ref.qvel, site_xpos, subtree_com, ctrl,
                                                                      xfrc), ref.time)
            outputs[name] = (state.fs.copy(), ctrl[:, ref.index.servo_ids].copy())
        new_carry, servo, force = ref.jax_tick(tick, layers, carry, episodes, ref.finite(expected_time))
        fs, _ = native_rows.pack_carry(jax.tree.map(np.asarray, new_carry))
        np.testing.assert_allclose(outputs["noisy"][0][:, :F.total], fs[:, :F.total], rtol=2e-4, atol=2e-4)
        np.testing.assert_allclose(outputs["noisy"][1], np.asarray(servo), rtol=2e-4, atol=5e-3)
        assert not np.allclose(outputs["noisy"][1], outputs["quiet"][1], rtol=0, atol=1e-6)  # the noise acts
        carry = new_carry
        ref.apply(np.asarray(servo), np.asarray(force))
        expected_time = ref.step(np.asarray(carry.alive), expected_time)


@pytest.fixture(scope="module")
def delayed():
    config = config_lib.load_config("smoke", [*LATENCY, "env.episode_steps=120"])
    return config, NativeBackend(config, 1, 1)


def _reference(backend: NativeBackend, thetas, episodes, num_ticks: int, delay: int):
    """The numba tick on one MjData, the controls set at every physics step n to those of tick (n - delay) // S
    (zero before the first): (final qpos, qvel, the controls applied per physics step (n, 3, 10), computed per tick)."""
    model, servo_ids, substeps = backend.model, backend.index.servo_ids, backend.config.env.substeps
    start = backend.run_recorded(thetas, episodes, 0).end  # the rows of tick 0, no tick run
    state = backend.kernel.resume(thetas, start.fs.copy(), start.ist.copy(), episodes)
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    data.qpos[:] = backend.initial_qpos(episodes)[0]
    mujoco.mj_forward(model, data)
    computed, applied, expected_time = [], [], 0.0
    for tick in range(num_ticks):
        sim = Sim(data.qpos[None], data.qvel[None], data.site_xpos[None].copy(), data.subtree_com[None].copy(),
                  data.ctrl[None], data.xfrc_applied[None])
        _, alive = backend.kernel.tick(state, tick, expected_time, sim, np.array([data.time]))
        assert alive
        computed.append(data.ctrl[servo_ids].copy())
        for j in range(substeps):
            source = (tick * substeps + j - delay) // substeps
            data.ctrl[servo_ids] = computed[source] if source >= 0 else 0.0
            applied.append(data.ctrl[servo_ids].copy())
            mujoco.mj_step2(model, data)
            mujoco.mj_step1(model, data)
        expected_time += substeps * backend.config.env.physics_dt_s
    return data.qpos.copy(), data.qvel.copy(), np.array(applied), np.array(computed), state


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0, 1, LATENCY_STEPS])
def test_the_compiled_rollout_applies_the_controls_late(delayed, delay):
    config, backend = delayed
    num_ticks, substeps = 40, config.env.substeps
    thetas = _theta(config)[None]
    episodes = backend.episodes(jax.random.PRNGKey(4)[None])
    assert int(episodes.latency_steps[0]) == LATENCY_STEPS  # the config's, drawn
    episodes = episodes.replace(latency_steps=jnp.full(1, delay, jnp.int32))
    qpos, qvel, applied, computed, state = _reference(backend, thetas, episodes, num_ticks, delay)
    # The controls switch `delay` physics steps after each tick: step n applies tick (n - delay) // S's.
    for n in range(len(applied)):
        source = (n - delay) // substeps
        np.testing.assert_array_equal(applied[n], computed[source] if source >= 0 else 0.0)
    assert not np.array_equal(computed[10], computed[11])
    run = backend.run_recorded(thetas, episodes, num_ticks)
    np.testing.assert_array_equal(run.end.qpos[0], qpos)
    np.testing.assert_array_equal(run.end.qvel[0], qvel)
    np.testing.assert_array_equal(run.end.fs, state.fs)
    assert run.end.ist[0, I.alive]
    if delay:
        on_time = backend.run_recorded(thetas, episodes.replace(latency_steps=jnp.zeros(1, jnp.int32)), num_ticks)
        assert not np.array_equal(on_time.end.qpos, run.end.qpos)


def test_the_jax_reference_refuses_latency(delayed):
    config, backend = delayed
    with pytest.raises(ConfigError, match="env.randomize.latency_s"):
        ReferenceBackend(config, 1, 1, model=backend.model)
    reference = ReferenceBackend(config_lib.load_config("smoke", ["env.episode_steps=120"]), 1, 1, model=backend.model)
    episodes = backend.episodes(jax.random.PRNGKey(4)[None])
    with pytest.raises(RuntimeError, match="latency"):
        reference.rollout(_theta(config)[None], episodes, 5)


@pytest.mark.slow
def test_mjx_applies_the_same_latency_and_noise_as_the_native_backend():
    """MJX (float32) against the native compiled rollouts (float64), with latency and noise: the pelvis paths
    agree over 0.2 s, closer than to the native rollouts without latency and noise."""
    from hzd_mjx.backends.mjx import MjxBackend

    ticks = 200
    config = config_lib.load_config(None, ["env.randomize.latency_s=[0.0015, 0.0015]", *NOISE,
                                           f"env.episode_steps={2 * ticks}"])
    mjx_backend = MjxBackend(config)
    thetas = np.tile(_theta(config), (2, 1))
    episodes = jax.vmap(mjx_backend.task.sample_episode)(jax.random.split(jax.random.PRNGKey(8), 2))
    assert np.all(np.asarray(episodes.latency_steps) == 3)
    _, mjx_path = mjx_backend.record_fn(jnp.asarray(thetas), episodes, ticks)
    native = NativeBackend(config, 2, 1, model=mjx_backend.model)
    errors = []
    for eps in (episodes, episodes.replace(latency_steps=jnp.zeros(2, jnp.int32), obs_noise_scale=jnp.zeros(2))):
        run = native.run_recorded(thetas, eps, ticks, capacity=ticks)
        assert np.all(run.recording.length == ticks)
        errors.append(np.abs(np.asarray(mjx_path) - run.recording.state[:, :, :3]).max())
    assert errors[0] < 0.005 and errors[0] < errors[1], errors
