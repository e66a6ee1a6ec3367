"""The benchmark scripts run end to end at tiny sizes and write their JSON; the pipelined native loop gives
the plain loop's results bit for bit. No timing is asserted anywhere: speed lives in benchmarks/RESULTS.md."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.backends.native import NativeBackend

BENCHMARKS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
THROUGHPUT_KEYS = {"backend", "device", "batch", "raw_steps_per_s", "closed_loop_steps_per_s",
                   "generation_samples_per_s", "ratio", "compile_s", "loadavg"}


def _run(script: str, *args: str, tmp_path: pathlib.Path) -> list[dict]:
    out = tmp_path / f"{script}.json"
    subprocess.run([sys.executable, str(BENCHMARKS / f"{script}.py"), *args, "--json", str(out)], check=True,
                   timeout=900)
    rows = json.loads(out.read_text())
    assert isinstance(rows, list) and rows
    return rows


def _positive(row: dict, keys) -> None:
    for key in keys:
        assert isinstance(row[key], (int, float)) and row[key] > 0, (key, row[key])


def test_throughput_native_writes_rows(tmp_path):
    rows = _run("throughput", "--backend", "native", "--batch", "4", "--episode-steps", "16", "--repeats", "1",
                "--pipelined", tmp_path=tmp_path)
    (row,) = rows
    assert THROUGHPUT_KEYS <= set(row) and row["backend"] == "native" and row["batch"] == 4
    _positive(row, ("raw_steps_per_s", "replay_steps_per_s", "closed_loop_steps_per_s",
                    "closed_loop_pipelined_steps_per_s", "generation_samples_per_s", "ratio", "ratio_replay",
                    "cpu_ratio_replay", "compile_s"))
    assert row["replay_identical"] is True  # the replay re-ran the closed loop's physics exactly


def test_throughput_mjx_writes_rows(tmp_path):
    # One measurement only: every MJX measurement is a separate 20-30 s compile on these CPUs.
    rows = _run("throughput", "--backend", "mjx", "--batch", "2", "--episode-steps", "4", "--repeats", "1",
                "--measure", "closed", tmp_path=tmp_path)
    (row,) = rows
    assert THROUGHPUT_KEYS <= set(row) and row["backend"] == "mjx" and row["batch"] == 2
    _positive(row, ("closed_loop_steps_per_s", "mjx_steps_computed_per_s", "compile_s"))
    assert row["raw_steps_per_s"] is None and row["ratio"] is None  # not measured, not invented


def test_throughput_episode_steps_config_keeps_the_presets_episode():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import throughput
    finally:
        sys.path.remove(str(BENCHMARKS))
    preset = config_lib.load_config("walk", [])
    own = throughput.load_config(throughput.parse_args(["--config", "walk", "--episode-steps", "config"]), 6, 500)
    assert own.env.episode_steps == preset.env.episode_steps != 500 and own.es.population_size == 6
    default = throughput.load_config(throughput.parse_args(["--config", "walk"]), 6, 500)
    assert default.env.episode_steps == 500
    given = throughput.load_config(throughput.parse_args(["--config", "walk", "--episode-steps", "40"]), 6, 500)
    assert given.env.episode_steps == 40
    for bad in ("0", "-4", "preset"):
        with pytest.raises(SystemExit):
            throughput.parse_args(["--episode-steps", bad])


def test_latency_writes_rows(tmp_path):
    rows = _run("latency", "--ticks", "50", "--warmup", "5", "--repeats", "1", tmp_path=tmp_path)
    assert {row["path"] for row in rows} == {"jax_jit", "numpy_export"}
    for row in rows:
        assert {"path", "device", "batch", "median_us", "p99_us", "max_us"} <= set(row)
        _positive(row, ("median_us", "mean_us", "p99_us", "max_us"))


@pytest.mark.parametrize("num_envs", [4, 7])
def test_pipelined_native_rollouts_are_bit_identical_to_the_plain_loop(num_envs):
    """Half-batches on a worker thread: same states, controls and results as the plain loop, falls included."""
    # A strict tilt limit makes the robots "fall" at different ticks, so early ends are covered.
    config = config_lib.load_config(None, ["env.episode_steps=400", "env.init_joint_noise_rad=0.3", "env.max_abs_angle_rad=0.03"])
    plain = NativeBackend(config, num_envs, 1)
    pipelined = NativeBackend(config, num_envs, 1, model=plain.model, pipeline=True)
    policy = plain.task.policy
    thetas = np.stack([np.asarray(policy.init(jax.random.PRNGKey(i))) * (1 + 2 * i) for i in range(num_envs)])
    keys = jax.random.split(jax.random.PRNGKey(1), num_envs)
    expected = plain.evaluate(thetas, keys)
    plain_qpos = plain.batch.bind("qpos").copy()
    result = pipelined.evaluate(thetas, keys)
    for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(result)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(pipelined.batch.bind("qpos"), plain_qpos)
    lengths = np.asarray(expected.length_steps)
    assert len(set(lengths.tolist())) > 1 and lengths.min() < config.env.episode_steps, lengths  # staggered ends
