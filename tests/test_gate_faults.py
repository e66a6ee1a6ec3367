"""The gate process fails without stalling training: a killed gate, a hung one, and none left behind.

The gate functions here run in the gate's second process ('spawn' imports this module there by name).
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from hzd_mjx import checkpoint, config as config_lib, gates
from hzd_mjx.trainer import Trainer

TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=1", "train.backend=native"]


def _record(generation: int) -> dict:
    return {"generation": generation, "passed": False, "num_pass": 5, "num_total": 12, "score": [5, 1.0, -1.0],
            "scenarios": {}, "wall_s": 0.0}


def kill_itself_at_generation_1(checkpoint_dir: str) -> dict:
    generation = checkpoint.load_params(checkpoint_dir)[2]["generation"]
    if generation == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return _record(generation)


def hang_at_generation_1(checkpoint_dir: str) -> dict:
    generation = checkpoint.load_params(checkpoint_dir)[2]["generation"]
    if generation == 1:
        time.sleep(3600)
    return _record(generation)


def _train(run_dir: pathlib.Path, gate_fn, *overrides: str) -> Trainer:
    config = config_lib.load_config("smoke", [*TINY, "train.gate_every=1", *overrides])
    trainer = Trainer(config, run_dir, gate_runner=gates.GateRunner(run_dir, gate_fn, timeout_s=config.train.gate_timeout_s))
    trainer.run(progress=False)
    return trainer


@pytest.mark.slow
def test_a_killed_gate_is_recorded_as_failed_and_the_next_is_gated(tmp_path, capsys):
    run_dir = tmp_path / "run"
    trainer = _train(run_dir, kill_itself_at_generation_1, "train.num_generations=3")
    lines = gates.read_gates(run_dir)
    assert lines[0]["generation"] == 1 and lines[0]["passed"] is False
    assert lines[0]["error"].startswith(f"gate process exited with code {-signal.SIGKILL}")
    assert [r["generation"] for r in lines if "score" in r][-1] == 3  # generation 2's may be skipped for 3's
    assert trainer.generation == 3 and (run_dir / "best").is_dir()
    assert "gate: generation 1: failed to run (gate process exited with code -9" in capsys.readouterr().out


@pytest.mark.slow
def test_a_hung_gate_times_out_and_training_goes_on(tmp_path):
    """The limit, 30 s, leaves a gate process's start (importing JAX, reading the checkpoint) time to spare."""
    run_dir = tmp_path / "run"
    start = time.perf_counter()
    trainer = _train(run_dir, hang_at_generation_1, "train.num_generations=3", "train.gate_timeout_s=30")
    lines = gates.read_gates(run_dir)
    assert lines[0] == {**lines[0], "generation": 1, "passed": False,
                        "error": "gate timed out after 30 s (train.gate_timeout_s) and was stopped"}
    assert any("score" in r for r in lines[1:]) and trainer.generation == 3
    assert time.perf_counter() - start < 600


def test_bad_gate_timeout_is_one_line():
    with pytest.raises(config_lib.ConfigError, match=r"^config: train.gate_timeout_s: must be > 0 s, got 0.0$"):
        config_lib.load_config("smoke", ["train.gate_timeout_s=0"])


DRIVER = """
import os, sys, time, pathlib
sys.path[:0] = [{tests!r}]
from hzd_mjx import gates
import test_gate_faults
run_dir = pathlib.Path({run_dir!r})
runner = gates.GateRunner(run_dir, test_gate_faults.hang_at_generation_1)
runner.submit({checkpoint!r}, 1)
print(runner._running[0].pid, flush=True)
time.sleep(3600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its new parent) counts as gone.
    try:
        return pathlib.Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


def test_no_gate_process_outlives_a_killed_trainer(tmp_path):
    """SIGKILL the trainer's process (no handler, no cleanup runs): its gate process ends within seconds."""
    config = config_lib.load_config("smoke", TINY)
    from hzd_mjx.hzd.policy import make_policy
    import jax

    mean = make_policy(config.policy).init(jax.random.PRNGKey(0))
    path = checkpoint.CheckpointManager(tmp_path / "run").save(1, None, mean, config_lib.to_dict(config))
    code = DRIVER.format(tests=str(pathlib.Path(__file__).parent), run_dir=str(tmp_path / "run"), checkpoint=str(path))
    driver = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        gate_pid = int(driver.stdout.readline())
        time.sleep(1.0)
        assert _alive(gate_pid)
        driver.kill()
        driver.wait()
        deadline = time.time() + 30
        while _alive(gate_pid) and time.time() < deadline:
            time.sleep(0.2)
        assert not _alive(gate_pid), "the gate process outlived its trainer"
    finally:
        driver.kill()
