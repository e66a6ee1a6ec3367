"""The benchmark scripts run end to end at tiny sizes and write their JSON. No timing is asserted anywhere: speed
lives in benchmarks/RESULTS.md."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from hzd_mjx import config as config_lib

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


@pytest.mark.slow
def test_throughput_native_writes_rows(tmp_path):
    rows = _run("throughput", "--backend", "native", "--batch", "4", "--episode-steps", "16", "--repeats", "1",
                tmp_path=tmp_path)
    (row,) = rows
    assert THROUGHPUT_KEYS <= set(row) and row["backend"] == "native" and row["batch"] == 4
    _positive(row, ("raw_steps_per_s", "replay_steps_per_s", "closed_loop_steps_per_s",
                    "generation_samples_per_s", "ratio", "ratio_replay",
                    "cpu_ratio_replay", "compile_s"))
    assert row["replay_identical"] is True  # the replay re-ran the closed loop's physics exactly


@pytest.mark.slow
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


@pytest.mark.slow
def test_latency_writes_rows(tmp_path):
    rows = _run("latency", "--ticks", "50", "--warmup", "5", "--repeats", "1", tmp_path=tmp_path)
    assert {row["path"] for row in rows} == {"jax_jit", "export"}
    for row in rows:
        assert {"path", "device", "batch", "median_us", "p99_us", "max_us"} <= set(row)
        _positive(row, ("median_us", "mean_us", "p99_us", "max_us"))



def _json(script: str, *args: str, tmp_path: pathlib.Path) -> dict:
    out = tmp_path / f"{script}.json"
    subprocess.run([sys.executable, str(BENCHMARKS / f"{script}.py"), *args, "--json", str(out)], check=True, timeout=900)
    return json.loads(out.read_text())


@pytest.mark.slow
def test_backend_agreement_writes_its_figures(tmp_path):
    row = _json("backend_agreement", "--population", "4", "--episode-s", "0.2", tmp_path=tmp_path)
    assert row["stage"] == "walk-5s" and row["population"] == 4 and row["physics_dt_s"] == 0.002
    for key in ("spearman", "mean_return_rel_diff", "median_abs_rel_diff", "same_outcome"):
        assert np.isfinite(row[key]), key
    assert len(row["members"]["native"]["return"]) == len(row["members"]["mjx"]["return"]) == 4


@pytest.mark.slow
def test_memory_samples_a_run(tmp_path):
    row = _json("memory", "--generations", "22", "--gate-every", "0", "--interval", "0.2",
                "env.episode_steps=200", "es.population_size=4", tmp_path=tmp_path)
    assert row["generations"] == 22 and row["gates_run"] == 0
    assert row["trainer_mb_at_end"] > 100 and row["trainer_peak_mb"] >= row["trainer_mb_at_end"]
    assert row["samples"][-1]["generation"] >= 20 and np.isfinite(row["growth"])
