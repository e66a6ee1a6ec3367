"""python -m hzd_mjx.info: JSON keys, the policy section, MJCF export, the checkpoint section."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import mujoco
import numpy as np

from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.info import main
from hzd_mjx.hzd.policy import make_policy


def _info_json(capsys, *args) -> dict:
    assert main(["--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_has_model_and_policy_keys(capsys):
    info = _info_json(capsys)
    model = info["model"]
    assert abs(model["total_mass_kg"] - 33.312) < 1e-3
    assert (model["nq"], model["nv"], model["nu"]) == (35, 32, 10)
    assert model["timestep_s"] == 0.0005 and model["equality_constraints"] == 4
    assert info["policy"] == {"num_inputs": 12, "num_outputs": 45, "num_params": 5069}
    assert info["versions"]["jax"] == "0.9.2" and info["versions"]["mujoco"] == "4.0.1"
    assert info["jax"]["devices"]
    assert info["machine"]["cores"] == os.cpu_count() and info["machine"]["cpu"]


def test_feet_variant_has_two_contact_pairs(capsys):
    info = _info_json(capsys, "--variant", "feet", "--timestep", "0.001")
    assert info["model"]["variant"] == "feet" and info["model"]["contact_pairs"] == 2
    assert info["model"]["timestep_s"] == 0.001


def test_export_xml_loads_in_plain_mujoco(tmp_path, capsys):
    path = tmp_path / "cassie.xml"
    _info_json(capsys, "--export-xml", str(path))
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nq == 35 and model.nkey == 1 and model.neq == 4


def test_checkpoint_section(tmp_path, capsys):
    config = config_lib.load_config("smoke")
    theta = np.asarray(make_policy(config.policy).init(jax.random.PRNGKey(1)))
    checkpoint.CheckpointManager(tmp_path).save(7, None, theta, config_lib.to_dict(config), {"best_return": 12.5})
    info = _info_json(capsys, "--checkpoint", str(tmp_path))
    assert info["checkpoint"]["generation"] == 7
    assert info["checkpoint"]["best_return"] == 12.5
    assert info["checkpoint"]["params_sha256"] == checkpoint.params_sha256(theta)


def test_missing_checkpoint_is_one_line(tmp_path):
    completed = subprocess.run([sys.executable, "-m", "hzd_mjx.info", "--checkpoint", str(tmp_path / "nope")],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 2
    assert len(completed.stderr.strip().splitlines()) == 1 and "nope" in completed.stderr
