"""Shared fixtures: models are built once per test session."""

from __future__ import annotations

import os
import pathlib

import pytest

from hzd_mjx import compile_cache

# The command-line tools' XLA compilation cache (`hzd_mjx.compile_cache`), for this test process and every
# process a test starts, in a folder of the checkout's own instead of the user's: a program compiled once (the
# smoke run's ask and tell, a backend's rollout) is loaded from disk by every later process that compiles it.
os.environ.setdefault(compile_cache.ENV, str(pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "xla"))
compile_cache.configure()  # before any test imports JAX

REFERENCE_DIR = pathlib.Path(__file__).resolve().parents[2] / "shared" / "reference"


@pytest.fixture(scope="session")
def reference_model_path() -> pathlib.Path:
    """The OSU reference Cassie (no meshes), when ../shared is present; skips otherwise."""
    path = REFERENCE_DIR / "cassie_osu_nomesh.xml"
    if not path.exists():
        pytest.skip(f"reference model not present at {path}")
    return path


@pytest.fixture(scope="session")
def full_model():
    from hzd_mjx.robot import cassie

    return cassie.make_model("full")


@pytest.fixture(scope="session")
def feet_model():
    from hzd_mjx.robot import cassie

    return cassie.make_model("feet")
