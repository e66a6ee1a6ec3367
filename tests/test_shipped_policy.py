"""The shipped policy (checkpoints/cassie_walk) walks the paper's fixed-speed scenario as evaluation scores it:
0.5 m/s for 20 s on the full model at the paper's rates, on the numba kernel that trains, without a fall and
with its per-step vx error under the target of its TRAINING.md. Its other figures are in that file."""

from __future__ import annotations

import pytest

import pathlib

import numpy as np

from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.evaluate import metrics, runner, scenarios, suite

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"
VX_ERROR_TARGET_MPS = 0.1  # fixed speed, TRAINING.md (the paper's tracking target)


def test_shipped_policy_tracks_half_a_metre_per_second_for_20_s():
    theta, config_dict, _ = checkpoint.load_params(SHIPPED)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    scenario = scenarios.builtin_scenarios()["fixed_speed"]
    assert scenario.duration_s == 20.0 and scenario.commands[0].vx == 0.5
    traj = runner.simulate(scenario, np.asarray(theta), config)
    entry = suite.summarize(scenario, traj)
    assert not entry["fell"] and entry["survived_s"] == 20.0, "the shipped policy fell"
    error = entry["tracking_error"]
    assert error["num_steps"] >= 20, error
    assert error["vx_mps"] < VX_ERROR_TARGET_MPS, error
    # And it walks, forward: a policy that stands still, or steps in place, fails here.
    steps = metrics.per_step_velocity(traj)
    assert len(steps.t_start) >= 50 and abs(steps.v[-10:, 0].mean() - 0.5) < VX_ERROR_TARGET_MPS, steps.v[-10:]
    assert traj.pelvis_pos[-1, 0] - traj.pelvis_pos[0, 0] > 8.0


ROBUST = SHIPPED.parent / "cassie_walk_robust"
BASE = SHIPPED.parent / "recipe_1khz-s0"  # the policy the robust one was trained on from (configs/robust.yaml)
# Models of the evaluation's default randomization (`evaluate --randomize 100`, seed 0) on which the base
# policy falls within the first second (its pelvis sinks below 0.75 m: heavier, with a payload, weaker motors)
# and the robust policy walks the 20 s (checkpoints/cassie_walk_robust/TRAINING.md).
HARD_MODELS = (3, 16, 43, 50)


def _fixed_speed_on_models(path, indices):
    from hzd_mjx.backends import common
    from hzd_mjx.evaluate import robustness

    theta, config_dict, _ = checkpoint.load_params(path)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    nominal = common.make_training_model(config)
    count = max(indices) + 1
    pool = robustness.eval_models(nominal, count, 0)
    draws = robustness.run_draws(count, 0, config.env.physics_dt_s, config.env.substeps)
    scenario = scenarios.builtin_scenarios()["fixed_speed"]
    trajectories = runner.simulate_batch([scenario] * len(indices), np.asarray(theta, np.float32), config, nominal,
                                         models=[pool[i].model for i in indices],
                                         episode_values=[draws[i][1] for i in indices])
    return [suite.summarize(scenario, traj) for traj in trajectories]


@pytest.mark.slow
def test_the_robust_policy_walks_where_its_base_policy_falls_and_still_tracks_on_the_nominal_model():
    robust = _fixed_speed_on_models(ROBUST, HARD_MODELS)
    assert all(not entry["fell"] and entry["survived_s"] == 20.0 for entry in robust), robust
    base = _fixed_speed_on_models(BASE, HARD_MODELS)
    assert all(entry["fell"] and entry["survived_s"] < 1.0 for entry in base), base
    theta, config_dict, _ = checkpoint.load_params(ROBUST)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    scenario = scenarios.builtin_scenarios()["fixed_speed"]
    entry = suite.summarize(scenario, runner.simulate(scenario, np.asarray(theta), config))
    assert not entry["fell"] and entry["tracking_error"]["vx_mps"] < VX_ERROR_TARGET_MPS, entry
