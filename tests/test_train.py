"""python -m hzd_mjx.train: the smoke preset end to end, exact resume (also after SIGKILL), config errors."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import optax
import pytest
from flax import struct

from hzd_mjx import checkpoint, config as config_lib, es
from hzd_mjx.train import main
from hzd_mjx.rundir import read_metrics
from hzd_mjx.trainer import Trainer, restart_schedules

TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=1", "train.backend=native"]


def _run_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hzd_mjx.train", "--no-progress", *args], capture_output=True,
                          text=True, timeout=timeout)


def _sha(run_dir) -> str:
    mean, _, _ = checkpoint.load_params(run_dir)
    return checkpoint.params_sha256(mean)


@struct.dataclass
class OldESState:
    """A frozen copy of the ES state's layout before the schedules were counted: it held their values."""

    mean: jax.Array
    opt_state: optax.OptState  # optax.adamw's state
    sigma: jax.Array
    learning_rate: jax.Array
    generation: jax.Array
    best_fitness: jax.Array
    best_member: jax.Array


def _rewrite_in_the_old_layout(run_dir) -> list[str]:
    """Replaces run_dir's checkpoints by its newest, its ES state as an OldESState; returns the saved state_spec."""
    trainer = Trainer(config_lib.load_config(run_dir / "config.yaml"), run_dir, resume=True, print_fn=lambda line: None)
    state, strategy = trainer.state["es"], trainer.strategy
    old = OldESState(mean=state.mean, opt_state=state.opt_state.inner_state, sigma=strategy.sigma(state),
                     learning_rate=strategy.learning_rate(state), generation=state.generation,
                     best_fitness=state.best_fitness, best_member=state.best_member)
    mean, config_dict, metadata = checkpoint.load_params(run_dir)
    for path in run_dir.glob("gen_*"):
        shutil.rmtree(path)
    reserved = ("generation", "num_params", "params_sha256", "state_sha256", "state_spec", "has_state")
    extras = {key: value for key, value in metadata.items() if key not in reserved}
    checkpoint.CheckpointManager(run_dir).save(metadata["generation"], {"es": old, "key": trainer.state["key"]}, mean,
                                               config_dict, extras)
    return checkpoint.load_params(run_dir)[2]["state_spec"]


@pytest.mark.slow
def test_smoke_preset_from_the_cli(tmp_path):
    run_dir = tmp_path / "smoke"
    completed = _run_cli("--config", "configs/smoke.yaml", "--run-dir", str(run_dir))
    assert completed.returncode == 0, completed.stderr[-2000:]
    assert (run_dir / "config.yaml").exists()
    assert len(list(run_dir.glob("gen_*"))) == 3  # checkpoint every generation, last 3 kept
    records = read_metrics(run_dir)
    assert [r["generation"] for r in records] == list(range(1, 11))
    for key in ("mean_return", "best_fitness", "mean_length_steps", "samples_per_s", "reward/vx"):
        assert np.isfinite(records[-1][key])
    assert any((run_dir / "tensorboard").iterdir())
    # The smoke preset learns: the mean return over its last three generations beats its first three.
    returns = [r["mean_return"] for r in records]
    assert np.mean(returns[-3:]) > np.mean(returns[:3]), returns
    saved = config_lib.load_config(run_dir / "config.yaml")
    assert saved.es.population_size == 16


@pytest.mark.slow
def test_resume_continues_exactly(tmp_path):
    straight = tmp_path / "straight"
    main(["--config", "smoke", "--run-dir", str(straight), *TINY, "train.num_generations=4"])
    split = tmp_path / "split"
    main(["--config", "smoke", "--run-dir", str(split), *TINY, "train.num_generations=2"])
    assert checkpoint.load_params(split)[2]["generation"] == 2
    assert main(["--run-dir", str(split), "--resume", "train.num_generations=4"]) == 0
    assert checkpoint.load_params(split)[2]["generation"] == 4
    assert _sha(split) == _sha(straight)
    generations = [r["generation"] for r in read_metrics(split)]
    assert generations == [1, 2, 3, 4]
    # A checkpoint whose ES state has the layout from before the schedules were counted resumes, bit for bit.
    old = tmp_path / "old"
    main(["--config", "smoke", "--run-dir", str(old), *TINY, "train.num_generations=2"])
    p = f"[{checkpoint.load_params(old)[2]['num_params']}]"
    assert _rewrite_in_the_old_layout(old) == ["<f4" + p, "<i4[]", "<f4" + p, "<f4" + p, "<f4[]", "<f4[]", "<i4[]", "<f4[]",
                                               "<f4" + p, "<u4[2]"]  # as an MJX run's generation-65 checkpoint has it
    assert main(["--run-dir", str(old), "--resume", "train.num_generations=4"]) == 0
    assert _sha(old) == _sha(straight)


@pytest.mark.slow
def test_resume_with_a_new_sigma_or_learning_rate_restarts_that_schedule(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=2"]) == 0
    assert main(["--run-dir", str(run_dir), "--resume", "train.num_generations=3", "es.learning_rate=0.005"]) == 0
    assert "es.learning_rate: 0.02 in the checkpoint's config, now 0.005" in capsys.readouterr().out
    assert main(["--run-dir", str(run_dir), "--resume", "train.num_generations=4", "es.sigma=0.01"]) == 0
    assert "es.sigma: 0.05 in the checkpoint's config, now 0.01" in capsys.readouterr().out
    records = read_metrics(run_dir)
    assert [r["generation"] for r in records] == [1, 2, 3, 4]
    assert [round(r["learning_rate"], 6) for r in records] == [0.02, 0.02, 0.005, 0.005]  # the rate each tell used
    assert [round(r["sigma"], 6) for r in records] == [0.05, 0.05, 0.05, 0.01]
    # Resumed without an override, the restored schedule goes on (no message, nothing reset).
    assert main(["--run-dir", str(run_dir), "--resume", "train.num_generations=5"]) == 0
    assert "schedule restarts" not in capsys.readouterr().out
    assert round(read_metrics(run_dir)[-1]["sigma"], 6) == 0.01


def test_a_changed_decay_or_floor_restarts_its_schedule_alone():
    strategy, params = es.make_es(config_lib.ESConfig(population_size=4, sigma=0.05, sigma_decay=0.5), 3)
    state = strategy.init(np.zeros(3, np.float32), params).replace(sigma_count=np.int32(2), learning_rate_count=np.int32(2))
    lines = []
    saved = {"sigma": 0.05, "sigma_decay": 1.0, "sigma_min": 0.001, "learning_rate": 0.01}
    restarted = restart_schedules(state, strategy, config_lib.ESConfig(sigma=0.05, sigma_decay=0.5), saved, say=lines.append)
    assert int(restarted.sigma_count) == 0 and int(restarted.learning_rate_count) == 2
    assert lines == ["es.sigma_decay: 1 in the checkpoint's config, now 0.5: the schedule restarts at 0.05 (the state had 0.05)"]
    lines.clear()
    same = restart_schedules(state, strategy, config_lib.ESConfig(sigma=0.05, sigma_decay=0.5),
                             {**saved, "sigma_decay": 0.5}, say=lines.append)
    assert int(same.sigma_count) == 2 and not lines


@pytest.mark.slow
def test_resume_after_sigkill(tmp_path):
    straight = tmp_path / "straight"
    assert main(["--config", "smoke", "--run-dir", str(straight), *TINY, "train.num_generations=6"]) == 0
    killed = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-m", "hzd_mjx.train", "--no-progress", "--config", "smoke",
                                "--run-dir", str(killed), *TINY, "train.num_generations=6", "env.episode_steps=1000"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and len(list(killed.glob("gen_*"))) < 2:
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    saved = checkpoint.load_params(killed)[2]["generation"]
    assert 1 <= saved < 6
    # Resume with the straight run's episode length (the killed run's was longer only to slow it down).
    assert main(["--run-dir", str(killed), "--resume", "env.episode_steps=200"]) == 0
    # The killed run trained its first generations on longer episodes, so compare it with a run that did the same.
    reference = tmp_path / "reference"
    assert main(["--config", "smoke", "--run-dir", str(reference), *TINY, "train.num_generations=" + str(saved),
                 "env.episode_steps=1000"]) == 0
    assert main(["--run-dir", str(reference), "--resume", "env.episode_steps=200", "train.num_generations=6"]) == 0
    assert _sha(killed) == _sha(reference)


@pytest.mark.slow
@pytest.mark.parametrize("override, key", [
    ("es.sigma=0", "es.sigma"),
    ("es.population_size=7", "es.population_size"),
    ("es.sigmaa=0.1", "es.sigmaa"),
    ("env.control_dt_s=0.0007", "env.control_dt_s"),
    ("controller.lean_leak=1.0", "controller.lean_leak"),
    ("controller.width_leak=0.1", "controller.width_leak"),  # the smoke preset's step ends are measured
    ("train.native_tick=jax", "train.native_tick"),  # retired: training on native always runs the numba kernel
    ("policy.hidden_sizes=[128]", "policy.hidden_sizes"),  # the numba kernel's 64-unit cap
])
def test_bad_config_fails_with_one_line_naming_the_key(tmp_path, override, key):
    completed = _run_cli("--config", "smoke", "--run-dir", str(tmp_path / "bad"), *override.split(), timeout=60)
    assert completed.returncode == 2
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], completed.stderr
    assert not (tmp_path / "bad").exists()


def test_population_must_divide_over_processes():
    from hzd_mjx.es import distributed

    with pytest.raises(config_lib.ConfigError, match="es.population_size"):
        distributed.check_divisible(6, 1, 4)


@pytest.mark.slow
def test_refuses_to_overwrite_a_run(tmp_path):
    run_dir = tmp_path / "run"
    assert main(["--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=1"]) == 0
    assert main(["--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=1"]) == 2


@pytest.mark.slow
def test_mjx_backend_trains_with_one_fused_program_per_generation(tmp_path):
    config = config_lib.load_config("smoke", ["train.backend=mjx", "env.episode_steps=100", "es.population_size=4",
                                              "train.num_generations=2"])
    trainer = Trainer(config, tmp_path / "mjx")
    assert trainer.backend_name == "mjx"
    records = trainer.run(progress=False)
    assert [r["generation"] for r in records] == [1, 2]
    for record in records:
        assert np.isfinite(record["mean_return"]) and record["mean_length_steps"] == 100
    mean, _, metadata = checkpoint.load_params(tmp_path / "mjx")
    assert metadata["generation"] == 2 and metadata["backend"] == "mjx"
    key_init, _ = jax.random.split(jax.random.PRNGKey(config.train.seed))
    assert not np.allclose(mean, np.asarray(trainer.policy.init(key_init)))  # the mean moved


@pytest.mark.slow
def test_training_curve_cli(tmp_path, capsys):
    from hzd_mjx import curve

    run_dir = tmp_path / "run"
    assert main(["--config", "smoke", "--run-dir", str(run_dir), "--no-progress", *TINY, "train.num_generations=2"]) == 0
    assert curve.main([str(run_dir)]) == 0
    png = run_dir / "training_curve.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "2 generations" in capsys.readouterr().out
    # Two stages end to end: generations continue, the stage boundary is reported.
    out = tmp_path / "stages.png"
    assert curve.main([str(run_dir), str(run_dir), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "2 stages, 4 generations" in capsys.readouterr().out
    (tmp_path / "empty").mkdir()
    assert curve.main([str(tmp_path / "empty")]) == 2
    assert "metrics.jsonl: no metrics records" in capsys.readouterr().err
    assert curve.main([str(run_dir), str(tmp_path / "empty")]) == 2


def test_the_main_job_on_a_cpu_is_the_walking_recipe(tmp_path):
    """`python -m hzd_mjx.train` with no --config runs configs/recipe.yaml on a CPU: stages, gates, and the
    stop at the first checkpoint that passes the paper's gate suite."""
    from hzd_mjx import train

    assert jax.default_backend() == "cpu" and train._default_preset() == "recipe"
    config, run_dir = train.resolve_config(train.build_parser().parse_args([]))
    assert run_dir.name.startswith("recipe-") and config == config_lib.load_config("recipe")
    assert config.train.stop_when == "paper_suite" and len(config.train.stages) >= 2
    assert any(dict(stage.overrides).get("train.gate_every", 0) > 0 for stage in config.train.stages)
