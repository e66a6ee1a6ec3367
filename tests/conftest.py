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


# The files whose module fixtures compile or simulate for minutes (benchmarks/RESULTS.md, "Test suite"), longest
# first. `pytest -n 2 --dist loadfile` hands whole files to whichever worker is free, in collection order: these
# go first so that the short files fill in around them and both workers finish together.
LONGEST_FIRST = ("test_peers.py", "test_process_faults.py", "test_backends.py", "test_eval_outputs.py",
                 "test_brax_env.py", "test_faults.py", "test_eval_parity.py", "test_sharding.py", "test_train.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order
