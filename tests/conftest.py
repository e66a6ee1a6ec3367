"""Shared fixtures: models are built once per test session."""

from __future__ import annotations

import pathlib

import pytest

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
