"""Domain randomization of the physics (issue 28): `env.randomize`, the randomized models
(`robot.randomize`), the native backend's pool and its assignment per episode, and the evaluation's
`--randomize`. Each drawn quantity must reach the model a simulation steps with."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import mujoco

from hzd_mjx import config as config_lib
from hzd_mjx.backends import common, native_ffi
from hzd_mjx.backends.native import NativeBackend
from hzd_mjx.backends.native_reference import ReferenceBackend
from hzd_mjx.config import ConfigError, RandomizeConfig
from hzd_mjx.evaluate import cli, robustness, suite
from hzd_mjx.evaluate.scenarios import Command, Scenario
from hzd_mjx.hzd.policy import make_policy
from hzd_mjx.robot import cassie, names, randomize
from hzd_mjx.task import episode as episode_lib

VALUES = {"mass_scale": 1.1, "payload_kg": 5.0, "friction": 0.4, "damping_scale": 2.0, "strength_scale": 0.8}
RANDOMIZE = ["env.randomize.mass_scale=[0.8, 1.2]", "env.randomize.payload_kg=[0, 10]", "env.randomize.friction=[0.25, 1.2]",
             "env.randomize.damping_scale=[0.5, 3]", "env.randomize.strength_scale=[0.7, 1.2]", "env.randomize.num_models=3"]


@pytest.fixture(scope="module")
def nominal() -> mujoco.MjModel:
    return common.make_training_model(config_lib.Config())


@pytest.fixture(scope="module")
def changed(nominal) -> mujoco.MjModel:
    return randomize.randomized_model(nominal, VALUES)


def _motor_dofs(model) -> np.ndarray:
    return np.array([model.jnt_dofadr[names.joint_id(model, joint)] for joint in names.MOTOR_JOINTS])


# ---------------------------------------------------------------------------------------------
# Config.


@pytest.mark.parametrize("override, key", [
    ("env.randomize.mass_scale=[0, 1.2]", "env.randomize.mass_scale"),
    ("env.randomize.mass_scale=[1.2, 0.8]", "env.randomize.mass_scale"),
    ("env.randomize.payload_kg=[-1, 5]", "env.randomize.payload_kg"),
    ("env.randomize.friction=[0, 1]", "env.randomize.friction"),
    ("env.randomize.friction=0.5", "env.randomize.friction"),
    ("env.randomize.damping_scale=[-1, 2]", "env.randomize.damping_scale"),
    ("env.randomize.strength_scale=[1]", "env.randomize.strength_scale"),
    ("env.randomize.num_models=0", "env.randomize.num_models"),
    ("env.randomize.latency_s=[-0.001, 0.001]", "env.randomize.latency_s"),
    ("env.randomize.latency_s=[0, 0.005]", "env.randomize.latency_s"),  # more than 2 ticks of 2 ms
    ("env.randomize.latency_s=[0.002, 0.001]", "env.randomize.latency_s"),
    ("env.randomize.obs_noise_scale=[-1, 1]", "env.randomize.obs_noise_scale"),
    ("env.randomize.obs_noise_scale=1", "env.randomize.obs_noise_scale"),
])
def test_bad_values_are_one_line_naming_the_key(override, key):
    with pytest.raises(ConfigError) as error:
        config_lib.load_config("smoke", [override])
    assert len(str(error.value).splitlines()) == 1 and key in str(error.value)


def test_randomization_loads_saves_and_says_whether_it_is_on(tmp_path):
    assert not config_lib.Config().env.randomize.enabled
    assert RandomizeConfig(friction=(1.0, 1.0)).enabled and RandomizeConfig(payload_kg=(2.0, 2.0)).enabled
    config = config_lib.load_config("smoke", RANDOMIZE)
    assert config.env.randomize.mass_scale == (0.8, 1.2) and config.env.randomize.friction == (0.25, 1.2)
    config_lib.save_config(config, tmp_path / "config.yaml")
    assert config_lib.load_config(tmp_path / "config.yaml") == config
    assert config_lib.load_config("smoke", ["env.randomize.friction=null"]).env.randomize.friction is None


def test_randomization_is_refused_by_the_jax_reference_and_the_retired_tick_key_only_takes_numba():
    with pytest.raises(ConfigError, match="env.randomize"):  # the reference steps one model for the batch
        ReferenceBackend(config_lib.load_config("smoke", RANDOMIZE), 2, 1)
    assert config_lib.load_config("smoke", [*RANDOMIZE, "train.backend=mjx"])  # batched fields
    # Older run directories' config.yaml hold train.native_tick: numba, which still loads as what it meant.
    assert config_lib.load_config("smoke", ["train.native_tick=numba"]) == config_lib.load_config("smoke")
    with pytest.raises(ConfigError, match="train.native_tick: was removed"):
        config_lib.load_config("smoke", ["train.native_tick=jax"])


# ---------------------------------------------------------------------------------------------
# The randomized models.


def test_each_value_reaches_its_model_fields(nominal, changed):
    pelvis = names.body_id(nominal, names.PELVIS_BODY)
    others = np.arange(1, nominal.nbody) != pelvis
    np.testing.assert_allclose(changed.body_mass[1:][others], 1.1 * nominal.body_mass[1:][others])
    np.testing.assert_allclose(changed.body_inertia[1:][others], 1.1 * nominal.body_inertia[1:][others])
    pelvis_mass = 1.1 * nominal.body_mass[pelvis]
    assert changed.body_mass[pelvis] == pytest.approx(pelvis_mass + 5.0)
    np.testing.assert_allclose(changed.body_inertia[pelvis], 1.1 * nominal.body_inertia[pelvis] * (pelvis_mass + 5.0) / pelvis_mass)
    floor = randomize.floor_contact_geoms(nominal)
    assert len(floor) >= 3  # the floor and both foot blades
    np.testing.assert_array_equal(changed.geom_friction[floor, 0], 0.4)
    rest = np.setdiff1d(np.arange(nominal.ngeom), floor)
    np.testing.assert_array_equal(changed.geom_friction[rest], nominal.geom_friction[rest])
    np.testing.assert_allclose(changed.dof_damping, 2.0 * nominal.dof_damping)
    servos = cassie.pd_actuator_ids(nominal).reshape(-1)
    np.testing.assert_allclose(changed.actuator_gainprm[servos, :3], 0.8 * nominal.actuator_gainprm[servos, :3])
    joints = [names.joint_id(nominal, joint) for joint in names.MOTOR_JOINTS]
    np.testing.assert_allclose(changed.jnt_actfrcrange[joints], 0.8 * nominal.jnt_actfrcrange[joints])
    assert changed.body_subtreemass[0] == pytest.approx(1.1 * nominal.body_subtreemass[0] + 5.0)
    assert nominal.geom_friction[floor[0], 0] == 1.0  # the nominal model is left as it was


def test_the_floor_contacts_see_the_drawn_friction(changed):
    data = mujoco.MjData(changed)
    data.qpos[:] = cassie.standing_qpos(changed)
    mujoco.mj_forward(changed, data)
    assert data.ncon >= 2
    np.testing.assert_array_equal(data.contact.friction[:data.ncon, 0], 0.4)


def test_strength_scales_the_delivered_torque_and_its_limit(nominal, changed):
    """The same servo controls: 0.8 times the joint torque below the limit, 0.8 times the limit above it."""
    servos = cassie.pd_actuator_ids(nominal)
    torques = []
    for model in (nominal, changed):
        for u0 in (5.0, 1e4):
            data = mujoco.MjData(model)
            data.qpos[:] = cassie.standing_qpos(model)
            data.ctrl[servos[0]], data.ctrl[servos[1]], data.ctrl[servos[2]] = u0, -20.0, -1.0
            mujoco.mj_forward(model, data)
            torques.append(data.qfrc_actuator[_motor_dofs(model)].copy())
    np.testing.assert_allclose(torques[2], 0.8 * torques[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(torques[3], 0.8 * torques[1], rtol=1e-9)
    limit = nominal.jnt_actfrcrange[[names.joint_id(nominal, j) for j in names.MOTOR_JOINTS], 1]
    np.testing.assert_allclose(torques[3], 0.8 * limit)


def test_draws_are_seeded_and_in_range(nominal):
    ranges = robustness.EVAL_RANDOMIZE
    pool = randomize.make_pool(nominal, ranges, 3, seed=7)
    again = randomize.make_pool(nominal, ranges, 2, seed=7)
    assert [p.values for p in pool[:2]] == [p.values for p in again]
    np.testing.assert_array_equal(pool[1].model.body_mass, again[1].model.body_mass)
    assert pool[0].values != randomize.make_pool(nominal, ranges, 1, seed=8)[0].values
    for entry in pool:
        assert set(entry.values) == set(randomize.QUANTITIES)
        for name, value in entry.values.items():
            low, high = getattr(ranges, name)
            assert low <= value <= high
    unchanged = randomize.make_pool(nominal, RandomizeConfig(mass_scale=(0.9, 1.1)), 1, seed=7)[0]
    assert unchanged.values["friction"] is None
    np.testing.assert_array_equal(unchanged.model.geom_friction, nominal.geom_friction)


def test_the_nominal_values_give_the_nominal_model(nominal):
    copy = randomize.randomized_model(nominal, {"mass_scale": 1.0, "payload_kg": 0.0, "damping_scale": 1.0,
                                                 "strength_scale": 1.0, "friction": None})
    assert randomize.same_sizes(copy, nominal)
    for name in ("body_mass", "body_inertia", "body_subtreemass", "dof_invweight0", "geom_friction", "dof_damping",
                 "actuator_gainprm", "jnt_actfrcrange"):
        np.testing.assert_allclose(getattr(copy, name), getattr(nominal, name), rtol=1e-12, err_msg=name)


# ---------------------------------------------------------------------------------------------
# The native backend's pool (the numba kernel compiles once for the module).


def _thetas(config, count: int) -> np.ndarray:
    theta = np.asarray(make_policy(config.policy).init(jax.random.PRNGKey(0)))
    return np.tile(theta, (count, 1))


@pytest.fixture(scope="module")
def randomized_backend() -> NativeBackend:
    config = config_lib.load_config("smoke", [*RANDOMIZE, "env.episode_steps=60"])
    return NativeBackend(config, 4)


@pytest.mark.slow
def test_the_pool_follows_the_episode_keys_and_reaches_the_simulations(randomized_backend):
    backend = randomized_backend
    assert len(backend.pool) == 3 and backend.sims is not None
    pair = jax.random.split(jax.random.PRNGKey(5), 2)
    keys = jax.numpy.concatenate([pair, pair])  # members i and i + 2 are an antithetic pair: one key
    result = backend.evaluate(_thetas(backend.config, 4), keys)
    slots = backend.model_slots(keys)
    np.testing.assert_array_equal(slots, [int(episode_lib.model_slot(k, 3)) for k in keys])
    assert slots[0] == slots[2] and slots[1] == slots[3]
    assert result.total_return[0] == result.total_return[2] and result.total_return[1] == result.total_return[3]
    by_address = {entry.model._address: entry for entry in backend.pool}
    for b, slot in enumerate(slots):
        entry = by_address[int(backend.sims.pointers[b, native_ffi.P_MODEL])]  # the model simulation b steps
        assert entry is backend.pool[slot] and backend.sims.models[b] is entry.model
        expected = randomize.randomized_model(backend.model, entry.values)
        for name in ("body_mass", "geom_friction", "dof_damping", "actuator_gainprm", "jnt_actfrcrange"):
            np.testing.assert_array_equal(getattr(entry.model, name), getattr(expected, name), err_msg=name)
        assert not np.array_equal(entry.model.body_mass, backend.model.body_mass)


def test_the_pool_changes_the_rollouts(randomized_backend):
    """The same episodes on the nominal model and on the pool's: different returns; the pool's again: the same bits."""
    backend = randomized_backend
    keys = jax.random.split(jax.random.PRNGKey(6), 4)
    thetas = _thetas(backend.config, 4)
    randomized = backend.evaluate(thetas, keys)
    backend.use_models(None)
    plain = backend.rollout(thetas, backend.episodes(keys))
    assert not np.array_equal(plain.total_return, randomized.total_return)
    backend.use_models([backend.pool[s].model for s in backend.model_slots(keys)])
    np.testing.assert_array_equal(backend.rollout(thetas, backend.episodes(keys)).total_return, randomized.total_return)
    backend.use_models(None)


@pytest.mark.slow
def test_without_randomization_every_simulation_steps_the_nominal_model(randomized_backend):
    config = config_lib.load_config("smoke", ["env.episode_steps=20"])
    backend = NativeBackend(config, 2)
    backend.evaluate(_thetas(config, 2), jax.random.split(jax.random.PRNGKey(1), 2))
    assert backend.pool == () and not backend.sims.randomized
    assert all(int(a) == backend.model._address for a in backend.sims.pointers[:, native_ffi.P_MODEL])


@pytest.mark.slow
def test_mjx_steps_the_native_backends_pool_as_batched_model_fields():
    """MJX (float32; the pool as batched mjx.Model leaves) against the native compiled rollouts (float64) on the
    same keys: the same pool and slots, and pelvis paths that agree over 0.2 s, closer than to the native
    rollouts on the nominal model."""
    from hzd_mjx.backends.mjx import MjxBackend

    ticks = 200
    config = config_lib.load_config(None, [*RANDOMIZE, f"env.episode_steps={2 * ticks}"])
    mjx_backend = MjxBackend(config)
    native = NativeBackend(config, 2, 1, model=mjx_backend.model)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    slots = np.asarray(mjx_backend.model_slots(keys))
    np.testing.assert_array_equal(slots, native.model_slots(keys))
    assert [entry.values for entry in mjx_backend.pool] == [entry.values for entry in native.pool]
    varying = {jax.tree_util.keystr(path) for i, (path, _) in enumerate(jax.tree_util.tree_flatten_with_path(
        mjx_backend.mjx_model)[0]) if i in mjx_backend.model_pool.varying}
    assert {".body_mass", ".geom_friction", ".dof_damping", ".actuator_gainprm", ".jnt_actfrcrange"} <= varying
    episodes = native.episodes(keys)
    thetas = _thetas(config, 2)
    _, mjx_path = mjx_backend.record_fn(jax.numpy.asarray(thetas), episodes, ticks, jax.numpy.asarray(slots))
    errors = []
    for models in ([native.pool[s].model for s in slots], None):
        native.use_models(models)
        run = native.run_recorded(thetas, episodes, ticks, capacity=ticks)
        assert np.all(run.recording.length == ticks)
        errors.append(np.abs(np.asarray(mjx_path) - run.recording.state[:, :, :3]).max())
    assert errors[0] < 0.005 and errors[0] < errors[1], errors


def test_the_jax_reference_refuses_randomization():
    config = config_lib.load_config("smoke", RANDOMIZE)
    with pytest.raises(ConfigError, match="env.randomize"):
        ReferenceBackend(config, 2)


# ---------------------------------------------------------------------------------------------
# The evaluation's --randomize.


def test_the_randomized_evaluation_reports_each_scenario(randomized_backend, tmp_path):
    config = config_lib.load_config("smoke")
    theta = _thetas(config, 1)[0]
    scenario = Scenario(name="short", duration_s=0.3, commands=(Command(0.0, 0.3, 0.0),))
    report = suite.evaluate(theta, config, [scenario], out_dir=str(tmp_path), randomize_models=2, randomize_seed=1)
    assert set(report["scenarios"]) == {"short"} and not report["errors"]
    entry = report["randomized"]["short"]
    assert entry["num_models"] == 2 and entry["seed"] == 1 and len(entry["runs"]) == 2
    assert entry["survival_rate"] == np.mean([not run["fell"] for run in entry["runs"]])
    assert entry["ranges"]["payload_kg"] == [0.0, 10.0] and entry["ranges"]["friction"] == [0.25, 1.2]
    assert entry["ranges"]["latency_s"] == [0.0, 0.002] and entry["ranges"]["obs_noise_scale"] == [0.0, 2.0]
    env = suite.eval_config(config).env
    models = robustness.eval_models(common.make_training_model(suite.eval_config(config)), 2, 1)
    draws = robustness.run_draws(2, 1, env.physics_dt_s, env.substeps)
    assert [run["values"] for run in entry["runs"]] == [{**m.values, **d[0]} for m, d in zip(models, draws)]
    for run in entry["runs"]:
        steps = run["values"]["latency_s"] / env.physics_dt_s
        assert 0 <= run["values"]["latency_s"] <= 0.002 and abs(steps - round(steps)) < 1e-9
        assert 0 <= run["values"]["obs_noise_scale"] <= 2.0
    percentiles = entry["tracking_error_percentiles"]
    assert percentiles["percentiles"] == [10, 50, 90] and set(percentiles) >= {"vx_mps", "vy_mps", "num_steps"}
    assert (tmp_path / entry["figure"]).is_file()
    assert json.loads((tmp_path / "report.json").read_text())["randomized"]["short"]["runs"] == entry["runs"]


def test_randomize_with_the_jax_tick_is_refused(tmp_path, capsys):
    status = cli.main(["--checkpoint", str(tmp_path), "--out", str(tmp_path / "out"), "--tick", "jax", "--randomize", "2"])
    message = capsys.readouterr().err.strip()
    assert status == 2 and len(message.splitlines()) == 1 and "--randomize" in message


def test_a_resumed_evaluation_reruns_randomized_models_of_another_count_or_seed():
    scenario = Scenario(name="short", duration_s=0.3, commands=(Command(0.0, 0.3, 0.0),))
    done = {"short": {"fell": False}, "randomized/short": {"num_models": 2, "seed": 1, "runs": []}}
    same = suite.plan_tasks([scenario], set(), randomize_models=2, randomize_seed=1)
    assert set(suite.reusable_results(same, done)) == {"short", "randomized/short"}
    for models, seed in ((3, 1), (2, 0)):
        other = suite.plan_tasks([scenario], set(), randomize_models=models, randomize_seed=seed)
        assert set(suite.reusable_results(other, done)) == {"short"}
