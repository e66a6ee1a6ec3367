"""Checkpoints: round trip, keep-K, damaged and partial checkpoints, parameters-only reading, errors."""

from __future__ import annotations

import hashlib
import pathlib
import shutil
import struct

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx import checkpoint, es
from hzd_mjx.checkpoint import CheckpointError, CheckpointManager
from hzd_mjx.config import ESConfig

NUM_PARAMS = 300
# orbax's async helpers complain on stderr when a read of a damaged checkpoint fails; harmless.
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

CONFIG = {"es": {"sigma": 0.02, "population_size": 8}, "env": {"command_vx_range": [-0.5, 1.0]}}


def training_state(seed: int) -> dict:
    """A training state like train.py's: ES state (with optax's), typed and raw keys, a counter."""
    strategy, params = es.make_es(ESConfig(population_size=8), NUM_PARAMS)
    state = strategy.init(jax.random.normal(jax.random.key(seed), (NUM_PARAMS,)), params)
    population, state = strategy.ask(jax.random.key(seed + 1), state, params)
    state, _ = strategy.tell(population, jnp.arange(8.0), state, params)
    return {"es": state, "key": jax.random.key(seed + 2), "raw_key": jax.random.PRNGKey(seed + 3), "episodes": np.int64(seed)}


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            assert jax.random.key_impl(x) == jax.random.key_impl(y)
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(x, y)


def save_generations(run_dir, generations, keep=5):
    manager = CheckpointManager(run_dir, keep=keep)
    states = {}
    for generation in generations:
        states[generation] = training_state(generation)
        manager.save(generation, states[generation], states[generation]["es"].mean, CONFIG, {"best_return": 10.0 + generation})
    return manager, states


def state_data_files(checkpoint_dir: pathlib.Path) -> list[pathlib.Path]:
    """The state item's array-data files (orbax's OCDBT chunks), largest first."""
    files = [f for f in (checkpoint_dir / "state").rglob("*") if f.is_file() and f.parent.name == "d"]
    return sorted(files, key=lambda f: f.stat().st_size, reverse=True)


def test_params_sha256_worked_value():
    expected = hashlib.sha256(struct.pack("<3f", 1.0, -2.5, 0.1)).hexdigest()
    assert checkpoint.params_sha256(np.array([1.0, -2.5, 0.1], np.float64)) == expected
    assert checkpoint.params_sha256(jnp.array([1.0, -2.5, 0.1])) == expected
    assert checkpoint.params_sha256(np.array([1.0, -2.5, 0.2])) != expected
    with pytest.raises(ValueError, match="1-D"):
        checkpoint.params_sha256(np.zeros((2, 2)))


def test_round_trip_identical_and_relocatable(tmp_path):
    manager, states = save_generations(tmp_path / "run", [3])
    template = training_state(99)
    restored, config_dict, metadata = manager.restore_latest(template)
    assert_trees_equal(restored, states[3])
    assert isinstance(restored["es"], es.ESState) and isinstance(restored["es"].mean, jax.Array)
    assert config_dict == CONFIG
    mean = states[3]["es"].mean
    assert metadata["generation"] == 3 and metadata["best_return"] == 13.0 and metadata["num_params"] == NUM_PARAMS
    assert metadata["params_sha256"] == checkpoint.params_sha256(mean)

    # Move the checkpoint elsewhere: nothing in it depends on where it was written.
    moved = tmp_path / "shipped" / "policy"
    shutil.copytree(manager.path(3), moved)
    shutil.copytree(tmp_path / "run", tmp_path / "moved_run")
    shutil.rmtree(tmp_path / "run")
    assert checkpoint.resolve_checkpoint(moved) == moved
    assert checkpoint.resolve_checkpoint(tmp_path / "moved_run") == tmp_path / "moved_run" / "gen_000003"
    for path in (moved, tmp_path / "moved_run"):
        loaded, config_dict, metadata = checkpoint.load_params(path)
        assert loaded.dtype == np.float32 and loaded.shape == (NUM_PARAMS,)
        np.testing.assert_array_equal(loaded, mean)
        assert config_dict == CONFIG and metadata["generation"] == 3
    restored, _, _ = checkpoint.restore(moved, template)
    assert_trees_equal(restored, states[3])


def test_a_run_directory_of_only_best_resolves_to_best(tmp_path):
    """A shipped run directory keeps best/ and no numbered checkpoint; a run that has both resolves to its newest."""
    manager, states = save_generations(tmp_path / "run", [2, 3])
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    shutil.copytree(manager.path(2), shipped / "best")
    assert checkpoint.resolve_checkpoint(shipped) == shipped / "best"
    np.testing.assert_array_equal(checkpoint.load_params(shipped)[0], states[2]["es"].mean)
    shutil.copytree(manager.path(2), tmp_path / "run" / "best")
    assert checkpoint.resolve_checkpoint(tmp_path / "run") == manager.path(3)


def test_keeps_last_k_and_refuses_to_overwrite(tmp_path):
    manager, states = save_generations(tmp_path, [1, 2, 3, 4, 5], keep=2)
    assert manager.generations() == [4, 5]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen_000004", "gen_000005"]
    # Saving the newest generation again with the same parameters is a no-op ...
    assert manager.save(5, states[5], states[5]["es"].mean, CONFIG) == manager.path(5)
    # ... anything that would overwrite an intact checkpoint is refused.
    with pytest.raises(CheckpointError, match="refusing to overwrite"):
        manager.save(5, states[4], states[4]["es"].mean, CONFIG)
    with pytest.raises(CheckpointError, match="not newer"):
        manager.save(3, states[4], states[4]["es"].mean, CONFIG)
    with pytest.raises(ValueError, match="reserved"):
        manager.save(6, states[4], states[4]["es"].mean, CONFIG, {"generation": 1})
    restored, _, metadata = manager.restore_latest(training_state(0))
    assert_trees_equal(restored, states[5])


@pytest.mark.parametrize("damage", ["truncate", "delete"])
def test_damaged_newest_falls_back_with_warning(tmp_path, damage):
    manager, states = save_generations(tmp_path, [1, 2])
    victim = state_data_files(manager.path(2))[0]
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    else:
        victim.unlink()
    with pytest.warns(UserWarning, match="gen_000002 is damaged"):
        restored, _, metadata = manager.restore_latest(training_state(0))
    assert metadata["generation"] == 1
    assert_trees_equal(restored, states[1])
    # Training resumed from generation 1 reaches generation 2 again: the damaged one is moved aside.
    with pytest.warns(UserWarning, match="moved to gen_000002.damaged-"):
        manager.save(2, states[1], states[1]["es"].mean, CONFIG)
    assert manager.generations() == [1, 2]
    assert len(list(tmp_path.glob("gen_000002.damaged-*"))) == 1
    restored, _, metadata = manager.restore_latest(training_state(0))
    assert metadata["generation"] == 2
    assert_trees_equal(restored, states[1])


def test_flipped_byte_is_caught_by_the_hashes(tmp_path):
    manager, states = save_generations(tmp_path, [1, 2])
    for item in ("params", "state"):
        victim = max((f for f in (manager.path(2) / item).rglob("*") if f.is_file() and f.parent.name == "d"),
                     key=lambda f: f.stat().st_size)
        data = bytearray(victim.read_bytes())
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="gen_000002 is damaged"):
        _, _, metadata = manager.restore_latest(training_state(0))
    assert metadata["generation"] == 1
    with pytest.warns(UserWarning, match="gen_000002 is damaged"):
        mean, _, metadata = checkpoint.load_params(tmp_path)
    assert metadata["generation"] == 1
    np.testing.assert_array_equal(mean, states[1]["es"].mean)


def test_partial_checkpoints_are_never_picked_up(tmp_path):
    manager, states = save_generations(tmp_path, [1])
    # What orbax leaves behind when a write is interrupted: a temporary directory, never renamed.
    shutil.copytree(manager.path(1), tmp_path / "gen_000009.orbax-checkpoint-tmp-1765650000000")
    # A write that fails part-way (the config is not JSON) leaves no checkpoint directory.
    with pytest.raises(Exception):
        manager.save(5, states[1], states[1]["es"].mean, {"bad": object()})
    assert not manager.path(5).exists()
    # A half-populated directory under a final name (not orbax's doing, e.g. a broken copy).
    (manager.path(7) / "params").mkdir(parents=True)
    shutil.copytree(manager.path(1) / "metadata", manager.path(7) / "metadata")
    assert manager.generations() == [1, 7]
    with pytest.warns(UserWarning, match="gen_000007 is damaged"):
        restored, _, metadata = manager.restore_latest(training_state(0))
    assert metadata["generation"] == 1
    with pytest.warns(UserWarning, match="gen_000007 is damaged"):
        assert checkpoint.resolve_checkpoint(tmp_path) == manager.path(1)


def test_an_older_layout_is_restored_through_its_converter(tmp_path):
    strategy, params = es.make_es(ESConfig(population_size=8, sigma=0.1, sigma_decay=0.5, sigma_min=0.01), NUM_PARAMS)
    state = training_state(4)["es"]
    # The ES state as the code before the schedules' counts held it: optax.adamw's state and the values.
    old = es.LegacyESState(mean=state.mean, opt_state=state.opt_state.inner_state, sigma=jnp.float32(0.025),
                           learning_rate=jnp.float32(0.01), generation=jnp.int32(5), best_fitness=state.best_fitness,
                           best_member=state.best_member)
    manager = CheckpointManager(tmp_path / "run")
    manager.save(5, {"es": old, "key": jax.random.key(1)}, old.mean, CONFIG)
    template = {"es": strategy.init(jnp.zeros(NUM_PARAMS), params), "key": jax.random.key(0)}
    with pytest.raises(CheckpointError, match="template does not match"):
        manager.restore_latest(template)
    layout = ({"es": strategy.legacy_template(), "key": jax.random.key(0)},
              lambda restored: {**restored, "es": strategy.from_legacy(restored["es"], params)})
    restored, _, _ = manager.restore_latest(template, layouts=[layout])
    assert jax.tree.structure(restored) == jax.tree.structure(template)
    new = restored["es"]
    assert int(new.sigma_count) == 2 and float(strategy.sigma(new)) == np.float32(0.025)  # 0.1 * 0.5 ** 2
    assert int(new.generation) == 5 and int(new.learning_rate_count) == 0
    assert_trees_equal(new.opt_state.inner_state, state.opt_state.inner_state)
    np.testing.assert_array_equal(new.mean, state.mean)
    assert_trees_equal(checkpoint.restore(manager.path(5), template, layouts=[layout])[0], restored)


def test_params_only_checkpoint_and_template_mismatch(tmp_path):
    manager = CheckpointManager(tmp_path / "params_only")
    mean = np.linspace(-1, 1, 50, dtype=np.float32)
    manager.save(0, None, mean, CONFIG, {"note": "export"})
    loaded, _, metadata = checkpoint.load_params(tmp_path / "params_only")
    np.testing.assert_array_equal(loaded, mean)
    assert metadata["note"] == "export" and metadata["has_state"] is False
    with pytest.raises(CheckpointError, match="parameters only"):
        manager.restore_latest(training_state(0))

    manager, _ = save_generations(tmp_path / "run", [1])
    strategy, params = es.make_es(ESConfig(population_size=8), NUM_PARAMS + 1)
    with pytest.raises(CheckpointError, match="template does not match"):
        manager.restore_latest(strategy.init(jnp.zeros(NUM_PARAMS + 1), params))
    assert manager.generations() == [1]  # an intact checkpoint is never treated as damaged


def test_clear_errors_for_missing_paths(tmp_path):
    with pytest.raises(CheckpointError, match="no such file or directory: .*nowhere"):
        checkpoint.load_params(tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="no valid checkpoint in"):
        checkpoint.load_params(tmp_path)
    with pytest.raises(CheckpointError, match="no valid checkpoint in"):
        CheckpointManager(tmp_path / "empty").restore_latest(training_state(0))
    with pytest.raises(ValueError, match="keep must be >= 1"):
        CheckpointManager(tmp_path, keep=0)
