"""The shipped policy (checkpoints/cassie_walk) walks: 10 s at a 0.5 m/s command on the full model at the
paper's rates without falling, stepping and going forward. Its tracking figures are in its TRAINING.md."""

from __future__ import annotations

import pathlib

import numpy as np

from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.evaluate import metrics, runner, scenarios, suite

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"


def test_shipped_policy_walks_10_s_at_half_a_metre_per_second():
    theta, config_dict, meta = checkpoint.load_params(SHIPPED)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    scenario = scenarios.constant_speed("ship_check", 0.5, 0.0, 10.0)
    traj = runner.simulate(scenario, np.asarray(theta), config)
    assert metrics.survived_s(traj, scenario.duration_s) == scenario.duration_s, "the shipped policy fell"
    assert not np.asarray(traj.fell, bool).any()
    # And it walks, forward: a policy that stands still, or steps in place, fails here.
    distance = float(traj.pelvis_pos[-1, 0] - traj.pelvis_pos[0, 0])
    assert distance > 1.5, f"went only {distance:.2f} m forward in 10 s at a 0.5 m/s command"
    steps = metrics.per_step_velocity(traj)
    assert len(steps.t_start) >= 25 and steps.v[-3:, 0].mean() > 0.25, steps.v[-3:]
