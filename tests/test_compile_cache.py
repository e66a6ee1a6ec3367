"""The command-line tools' XLA compilation cache (`hzd_mjx.compile_cache`): where it goes, that a second process
loads what the first compiled without a word on stderr, and that it can be turned off."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hzd_mjx import compile_cache

# A process as the CLIs start: configure() before JAX is imported, then one jitted program.
PROGRAM = ("from hzd_mjx import compile_cache; print(compile_cache.configure()); import jax, jax.numpy as jnp; "
           "print(float(jax.jit(lambda x: (x * 2.0 + 1.0).sum())(jnp.arange(5.0))))")
JAX_KEYS = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
            "JAX_COMPILATION_CACHE_MAX_SIZE", "TF_CPP_MIN_LOG_LEVEL")


def _run(env_changes: dict[str, str]) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in (*JAX_KEYS, compile_cache.ENV, "XDG_CACHE_HOME")}
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # PROGRAM compiles in milliseconds: cache it anyway
    env.update(env_changes)
    return subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=120, env=env)


def test_a_second_process_loads_the_first_ones_compile_silently(tmp_path):
    folder = tmp_path / "xla"
    first = _run({compile_cache.ENV: str(folder)})
    assert first.returncode == 0, first.stderr
    assert first.stdout.split() == [str(folder), "25.0"]
    entries = sorted(p.name for p in folder.iterdir())
    assert entries, "the first process cached nothing"
    second = _run({compile_cache.ENV: str(folder)})
    assert second.returncode == 0 and second.stdout == first.stdout
    assert second.stderr == "", second.stderr  # XLA logs each cached program it loads: kept off the output
    assert sorted(p.name for p in folder.iterdir()) == entries  # loaded, not compiled and written again


def test_the_default_folder_is_the_users_cache_and_off_turns_it_off(tmp_path):
    done = _run({"XDG_CACHE_HOME": str(tmp_path)})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[0] == str(tmp_path / "hzd_mjx" / "xla")
    assert any((tmp_path / "hzd_mjx" / "xla").iterdir())
    off = _run({"XDG_CACHE_HOME": str(tmp_path / "other"), compile_cache.ENV: "off"})
    assert off.returncode == 0 and off.stdout.split() == ["None", "25.0"], off.stderr
    assert not (tmp_path / "other").exists()


@pytest.mark.parametrize("value", ["off", "OFF"])
def test_cache_dir_reads_the_switch(monkeypatch, value):
    monkeypatch.setenv(compile_cache.ENV, value)
    assert compile_cache.cache_dir() is None
