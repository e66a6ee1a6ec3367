"""The numba kernel of the native backend (`backends/native_loops.py`) against the JAX task tick
(`backends/native_reference.py`).

Tick by tick along real trajectories (each tick starts both from the JAX tick's previous state, so that no
drift hides or excuses a difference): every controller state field, the totals, and the controls and push
forces written to MuJoCo. Then whole rollouts through `NativeBackend.evaluate`, falls and a NaN included.
Configurations cover the options the kernel branches on: measured and nominal step ends, leaks, the
step-means lateral derivative, touchdown swaps, mirrored observations, command changes, pushes, step terms,
turning (yaw-rate commands, the heading feedback, a turn clipped).
"""

from __future__ import annotations

import dataclasses

import jax
import numba
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.backends import make_backend, native_ffi, native_rows
from hzd_mjx.backends.native import NativeBackend
from hzd_mjx.backends.native_reference import ReferenceBackend
from hzd_mjx.kernel.core import Sim
from hzd_mjx.kernel.state import F, I, R
from hzd_mjx.task import core

NUM_ENVS = 6
PUSHES = ["env.push_probability=1.0", "env.push_time_range_s=[0.05,0.2]", "env.push_force_range_N=[30,60]",
          "env.command_resample_s=0.15", "env.command_time_jitter_s=0.05", "env.command_edge_probability=0.3",
          "reward.step_vx=0.1", "reward.step_vy=0.05", "reward.alive_bonus=0.02"]  # off-grid changes, edge commands
VARIANTS = {
    "default": ["env.episode_steps=1200"],  # the paper's rates: 2 kHz physics, 1 kHz ticks; measured step ends
    "walk_leaky": ["env.episode_steps=1200", "controller.width_leak=0.2", "controller.lean_leak=0.1",
                   "controller.lateral_derivative=step_means", "policy.mirror_observation=true", *PUSHES],
    "touchdown": ["env.episode_steps=1200", "controller.touchdown_swap=true", "controller.touchdown_height_m=0.05",
                  *PUSHES],
    # Turning: yaw-rate commands (resampled, edges included) and the heading feedback.
    "turning": ["env.episode_steps=1200", "env.command_yaw_rate_range=[-0.5,0.5]", "controller.heading_gain=0.5",
                "controller.turn_max_rad=0.15", "controller.step_end_posture=nominal", *PUSHES],
}
PRESETS = {"default": None, "walk_leaky": "walk", "touchdown": "cpu", "turning": None}


def _config(name: str) -> config_lib.Config:
    return config_lib.load_config(PRESETS[name], [*VARIANTS[name], f"es.population_size={NUM_ENVS}"])


def _population(backend, sigma: float = 0.3) -> np.ndarray:
    """A wide population around a fresh initialisation, so that some robots fall within the episode."""
    policy = backend.task.policy
    mean = np.asarray(policy.init(jax.random.PRNGKey(3)))
    noise = np.asarray(jax.random.normal(jax.random.PRNGKey(4), (NUM_ENVS, policy.num_params)))
    return (mean + sigma * noise * np.asarray(policy.noise_scale(5.0))).astype(np.float32)


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def variant(request):
    config = _config(request.param)
    reference = ReferenceBackend(config, NUM_ENVS, 1)
    numba_backend = NativeBackend(config, NUM_ENVS, 1, model=reference.model)
    return request.param, config, reference, numba_backend, _population(reference)


def _expected(carry: core.Carry) -> tuple[np.ndarray, np.ndarray]:
    return native_rows.pack_carry(jax.tree.map(np.asarray, carry))


def _kernel_tick_by_tick(kernel, ref: ReferenceBackend, thetas, episodes) -> core.RolloutResult:
    """The numba kernel's tick (`Kernel.tick`) on the reference's batch, stepped by it, tick after tick."""
    env = ref.config.env
    ref.reset(ref.initial_qpos(episodes))
    state = kernel.start(thetas, ref.initial_carry(thetas, episodes), episodes)
    ctrl, xfrc = ref.batch.bind("ctrl"), ref.batch.bind("xfrc_applied")  # live views: the kernel writes them
    expected_time = 0.0
    for tick in range(env.num_ticks):
        alive, num_alive = kernel.tick(state, tick, expected_time, Sim(ref.qpos, ref.qvel, *ref.kinematics(), ctrl, xfrc),
                                       ref.time)
        if not num_alive:
            break
        expected_time = ref.step(alive, expected_time)
    return kernel.result(state, env.substeps)


@pytest.mark.slow
def test_every_tick_matches_the_jax_tick_along_real_trajectories(variant):
    name, config, ref, numba_backend, thetas = variant
    kernel = numba_backend.kernel
    keys = jax.random.split(jax.random.PRNGKey(7), NUM_ENVS)
    episodes = ref.episodes(keys)
    ref.reset(ref.initial_qpos(episodes))
    carry = ref.initial_carry(thetas, episodes)
    layers = ref.layers(thetas)
    ctrl, xfrc = np.zeros((NUM_ENVS, ref.model.nu)), np.zeros((NUM_ENVS, ref.model.nbody, 6))  # the kernel's outputs
    expected_time, swaps, falls, captures, turns = 0.0, 0, 0, 0, []
    for tick in range(config.env.num_ticks):
        state = kernel.start(thetas, carry, episodes)  # the JAX tick's state before this tick
        site_xpos, subtree_com = ref.kinematics()
        alive, num_alive = kernel.tick(state, tick, expected_time, Sim(ref.qpos, ref.qvel, site_xpos, subtree_com,
                                                                       ctrl, xfrc), ref.time)
        alive = alive.copy()
        assert num_alive == alive.sum()
        new_carry, servo, force = ref.jax_tick(tick, layers, carry, episodes, ref.finite(expected_time))
        fs, ist = _expected(new_carry)
        # A robot that has ended keeps its totals; the JAX tick still advances its controller, which nothing
        # reads, and the kernel does not: compare the controller state of the robots that were alive.
        was = np.asarray(carry.alive)
        totals = [I.alive, I.num_ticks, I.diverged]
        np.testing.assert_array_equal(state.ist[:, totals], ist[:, totals], err_msg=f"{name}: totals at tick {tick}")
        np.testing.assert_array_equal(state.ist[was], ist[was], err_msg=f"{name}: int state at tick {tick}")
        np.testing.assert_allclose(state.fs[:, F.total:], fs[:, F.total:], rtol=2e-4,
                                   atol=2e-4, err_msg=f"{name}: reward totals at tick {tick}")
        np.testing.assert_allclose(state.fs[was], fs[was], rtol=2e-4, atol=2e-4,
                                   err_msg=f"{name}: float state at tick {tick}")
        np.testing.assert_array_equal(alive, np.asarray(new_carry.alive))
        servo, force = np.asarray(servo), np.asarray(force)
        for row, ids in enumerate(ref.index.servo_ids):
            np.testing.assert_allclose(ctrl[:, ids], servo[:, row], rtol=2e-4, atol=5e-3,
                                       err_msg=f"{name}: servo row {row} at tick {tick}")
        np.testing.assert_allclose(xfrc[:, ref.index.layout.pelvis_body, :3], force, rtol=1e-6, atol=1e-6)
        before = _expected(carry)[1]
        swaps += int((ist[:, I.step_count] > before[:, I.step_count]).sum())
        captures += int((ist[:, I.mid_captured] > before[:, I.mid_captured]).sum())
        falls += int((np.asarray(carry.alive) & ~np.asarray(new_carry.alive)).sum())
        turns.append(np.abs(fs[was][:, [F.heading_d, F.turn_delta]]).max(axis=0, initial=0.0))
        carry = new_carry
        if not alive.any():
            break
        ref.apply(servo, force)
        expected_time = ref.step(alive, expected_time)
    # The trajectories exercised what they were meant to.
    assert swaps >= NUM_ENVS and captures >= 1, (swaps, captures)  # touchdown swaps often come before mid-step
    assert falls >= 1 or name == "default", "no robot fell: termination was not compared"
    if name == "turning":  # headings were commanded, and some step's turn was clipped
        heading, turn = np.max(turns, axis=0)
        assert heading > 0.05 and turn == pytest.approx(config.controller.turn_max_rad), (heading, turn)


@pytest.mark.slow
def test_rollouts_agree_with_the_jax_backend(variant):
    name, config, ref, numba_backend, thetas = variant
    keys = jax.random.split(jax.random.PRNGKey(11), NUM_ENVS)
    expected = ref.evaluate(thetas, keys)
    got = numba_backend.evaluate(thetas, keys)
    np.testing.assert_array_equal(got.diverged, expected.diverged)
    # Float32 against float64 over hundreds of ticks: a fall may come one tick apart, not more.
    assert np.all(np.abs(got.length_steps - expected.length_steps) <= config.env.substeps), (got.length_steps,
                                                                                              expected.length_steps)
    np.testing.assert_allclose(got.total_return, expected.total_return, rtol=5e-3)
    np.testing.assert_allclose(got.terms, expected.terms, rtol=5e-3, atol=1e-4)
    assert got.length_steps.min() < config.env.episode_steps or name == "default"  # some fell...
    assert got.length_steps.max() > 100 * config.env.substeps  # ...and some walked a while


@pytest.mark.slow
def test_compiled_rollouts_equal_the_tick_by_tick_loop_bit_for_bit(variant):
    """The compiled rollout (each simulation's episode on one thread, MuJoCo stepped from numba) against the
    numba tick run tick by tick on the reference's `Batch`: the same results and the same final states, to the
    bit."""
    name, config, ref, numba_backend, thetas = variant
    episodes = ref.episodes(jax.random.split(jax.random.PRNGKey(13), NUM_ENVS))
    run = numba_backend.run_recorded(thetas, episodes, config.env.num_ticks)
    compiled = run.result
    expected = _kernel_tick_by_tick(numba_backend.kernel, ref, thetas, episodes)
    for field in ("total_return", "terms", "length_steps", "diverged"):
        np.testing.assert_array_equal(getattr(compiled, field), getattr(expected, field), err_msg=field)
    np.testing.assert_array_equal(run.end.qpos, ref.qpos)
    np.testing.assert_array_equal(run.end.qvel, ref.qvel)
    assert compiled.length_steps.min() < config.env.episode_steps or name == "default"  # falls ended some early


def test_compiled_rollouts_on_two_threads_equal_one_thread_bit_for_bit():
    """Threads take the simulations one at a time from a shared counter; which thread runs which simulation
    changes nothing in its results."""
    config = _config("walk_leaky")
    one = NativeBackend(config, NUM_ENVS, 1)
    two = NativeBackend(config, NUM_ENVS, 2, model=one.model)
    thetas = _population(one)
    episodes = one.episodes(jax.random.split(jax.random.PRNGKey(17), NUM_ENVS))
    one_run, two_run = (b.run_recorded(thetas, episodes, config.env.num_ticks) for b in (one, two))
    expected, got = one_run.result, two_run.result
    for field in ("total_return", "terms", "length_steps", "diverged"):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=field)
    np.testing.assert_array_equal(two_run.end.qpos, one_run.end.qpos)
    assert len(set(expected.length_steps.tolist())) > 1  # episodes of different lengths: the hand-out mattered


@numba.njit(cache=False)
def _record_takes(counter, taken):
    b = native_ffi.take(counter)
    while b < taken.shape[0]:
        taken[b] += 1
        b = native_ffi.take(counter)


@numba.njit(parallel=True, cache=False)
def _take_all(num_workers, counter, taken):
    for _ in numba.prange(num_workers):
        _record_takes(counter, taken)


@pytest.mark.parametrize("num_items", [1, 3, 257])
def test_the_shared_counter_hands_out_every_simulation_once(num_items):
    with native_ffi.episode_threads(0) as threads:
        for num_workers in sorted({1, threads, threads + 2}):
            counter, taken = np.zeros(1, np.int64), np.zeros(num_items, np.int64)
            _take_all(num_workers, counter, taken)
            np.testing.assert_array_equal(taken, np.ones(num_items, np.int64))
            assert counter[0] == num_items + num_workers  # each worker's last take found nothing left


def test_the_compiled_physics_steps_as_the_batch_does():
    config = _config("default")
    ref = ReferenceBackend(config, 3, 1)
    sims = native_ffi.Simulations(ref.model, 3, native_ffi.mujoco_functions())
    episodes = ref.episodes(jax.random.split(jax.random.PRNGKey(2), 3))
    qpos = ref.initial_qpos(episodes)
    qvel = np.random.default_rng(0).normal(0.0, 0.2, (3, ref.model.nv))
    ref.reset(qpos, qvel)
    sims.reset(qpos, qvel)
    servo = np.zeros((3, *ref.index.servo_ids.shape))
    servo[:, 0] = 0.5  # some torque (the u0 row)
    ref.apply(servo, np.zeros((3, 3)))
    for data in sims.datas:
        data.ctrl[ref.index.servo_ids[0]] = 0.5
    expected_time = 0.0
    for _ in range(40):
        expected_time = ref.step(np.ones(3, bool), expected_time)
    sims.step(40, config.env.substeps, 1)
    for field, expected in zip(("qpos", "qvel", "site_xpos", "subtree_com"), (ref.qpos, ref.qvel, *ref.kinematics())):
        np.testing.assert_array_equal(np.stack([getattr(d, field) for d in sims.datas]), expected, err_msg=field)
    assert np.abs(ref.qpos - qpos).max() > 1e-3  # it moved


def test_nan_in_one_simulation_is_a_fall_with_the_worst_return():
    """A run continued from a saved state (`KernelStart`) in which one simulation's qpos holds a NaN: that one
    diverges at once, with the worst return; the others go on as in the clean continuation."""
    config = _config("default")
    backend = NativeBackend(config, NUM_ENVS, 1)
    thetas = _population(backend, sigma=0.03)
    episodes = backend.episodes(jax.random.split(jax.random.PRNGKey(5), NUM_ENVS))
    first = backend.run_recorded(thetas, episodes, 40)
    clean = backend.run_recorded(thetas, episodes, config.env.num_ticks - 40, start=first.end).result
    corrupt_qpos = first.end.qpos.copy()
    corrupt_qpos[2, 9] = np.nan
    with pytest.warns(RuntimeWarning, match="diverged"):
        corrupted = backend.run_recorded(thetas, episodes, config.env.num_ticks - 40,
                                         start=dataclasses.replace(first.end, qpos=corrupt_qpos)).result
    assert bool(corrupted.diverged[2]) and corrupted.total_return[2] == core.WORST_RETURN
    assert corrupted.length_steps[2] == 40 * config.env.substeps
    others = [0, 1, 3, 4, 5]
    np.testing.assert_array_equal(corrupted.total_return[others], clean.total_return[others])
    assert not corrupted.diverged[others].any() and not clean.diverged.any()


def test_without_mujocos_library_the_native_backend_is_refused(monkeypatch):
    config = _config("default")
    monkeypatch.setattr(native_ffi, "mujoco_functions", lambda: None)
    with pytest.raises(RuntimeError, match="library was not found"):
        NativeBackend(config, 2, 1)


@pytest.mark.slow
def test_the_reference_records_the_jax_carry_and_the_native_backend_is_the_kernel():
    config = config_lib.Config()  # the package defaults
    reference = ReferenceBackend(config, 2, 1)
    thetas = np.stack([np.asarray(reference.task.policy.init(jax.random.PRNGKey(i))) for i in range(2)])
    episodes = reference.episodes(jax.random.split(jax.random.PRNGKey(0), 2))
    seen = []
    reference.rollout(thetas, episodes, num_ticks=3, recorder=lambda tick, t, batch, carry: seen.append(carry))
    assert len(seen) == 3 and isinstance(seen[0], core.Carry)  # the recorder saw the JAX task's carries
    assert isinstance(make_backend(config, "native", num_envs=2, model=reference.model), NativeBackend)


def test_recorded_rollouts_equal_unrecorded_ones_and_record_every_tick(variant):
    """`NativeBackend.run_recorded`: recording changes no bit of the results or states; each simulation runs its
    own number of ticks; the rows are the states the ticks read (row 0 the reset pose, row k + 1 the state after
    row k's physics; a run continued from a saved start goes on as the one run did, to the solver's warm start),
    and a fall's row is the last."""
    name, config, ref, numba_backend, thetas = variant
    episodes = ref.episodes(jax.random.split(jax.random.PRNGKey(13), NUM_ENVS))
    limits = np.array([config.env.num_ticks, 50, 1, config.env.num_ticks, 120, 7])
    plain = numba_backend.run_recorded(thetas, episodes, limits)
    recorded = numba_backend.run_recorded(thetas, episodes, limits, capacity=int(limits.max()))
    assert plain.recording is None
    for field in ("total_return", "terms", "length_steps", "diverged"):
        np.testing.assert_array_equal(getattr(recorded.result, field), getattr(plain.result, field), err_msg=field)
    np.testing.assert_array_equal(recorded.end.qpos, plain.end.qpos)
    # One run of the full episode gives the same results as the compiled rollout where the limit is the episode's.
    whole = numba_backend.rollout(thetas, episodes)
    full = limits == config.env.num_ticks
    np.testing.assert_array_equal(recorded.result.total_return[full], whole.total_return[full])
    record, nq = recorded.recording, numba_backend.model.nq
    ticks_alive = recorded.result.length_steps // config.env.substeps
    fell = record.ticks[np.arange(NUM_ENVS), np.maximum(record.length - 1, 0), R.alive] == 0
    np.testing.assert_array_equal(record.length, np.where(fell, ticks_alive + 1, limits))
    np.testing.assert_array_equal(record.length <= limits, True)
    np.testing.assert_allclose(record.state[:, 0, :nq], ref.initial_qpos(episodes), atol=1e-6)
    assert fell.any() or name == "default"
    # Row k + 1 is where a run of k + 1 ticks stops, and a run continued from its end goes on as one run does.
    short = numba_backend.run_recorded(thetas, episodes, 30)
    np.testing.assert_array_equal(short.end.qpos[0], record.state[0, 30, :nq])
    rest = numba_backend.run_recorded(thetas, episodes, 20, capacity=20, start=short.end)
    walked = [b for b in range(NUM_ENVS) if min(record.length[b], limits[b]) >= 50]
    assert walked
    for b in walked:  # the continuation restarts MuJoCo's solver warm start (mj_resetData), so not to the bit
        np.testing.assert_array_equal(rest.recording.state[b, 0], record.state[b, 30])
        np.testing.assert_allclose(rest.recording.state[b, :20], record.state[b, 30:50], atol=1e-6)
        np.testing.assert_array_equal(rest.recording.ticks[b, :20, :R.force],
                                      record.ticks[b, 30:50, :R.force])
    commands = record.ticks[0, :record.length[0], R.command:R.command + 3]
    assert set(map(tuple, commands.astype(np.float32))) <= set(map(tuple, np.asarray(episodes.command[0])))
