"""Evaluation scores the code that trained: the numba kernel's recorded runs of the shipped policy agree with
the JAX reference tick's on the paper's fixed-speed (20 s) and varying-speed (30 s) scenarios, and on the first
second of a turning circle (which the shipped policy, trained without turning, survives), on the full model at the
paper's rates, each at batch 1."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.evaluate import runner, scenarios, suite

# Every test here shares one module fixture that evaluates the shipped policy on both ticks (minutes).
pytestmark = pytest.mark.slow

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"
NAMES = ("fixed_speed", "varying_speed")
TRACKING_TOLERANCE_MPS = 0.005  # the evaluation issue's bound between the two ticks
# The varying-speed paths agree to 1e-5 m until here at least: the shipped policy's until 29.5 s (3.8e-5 m at most
# over the 30 s, measured), the 1 kHz recipe's seed 0 until 10.18 s (1.2 mm at most).
PATHS_AGREE_S = 10.0
TURNING = scenarios.Scenario("turning_parity", 1.0, (scenarios.Command(0.0, 0.5, 0.0, 0.3),))


@pytest.fixture(scope="module")
def runs():
    theta, config_dict, _ = checkpoint.load_params(SHIPPED)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    chosen = [scenarios.builtin_scenarios()[name] for name in NAMES] + [TURNING]
    # Batch 1: one simulation per run, as a robot's controller runs (the export, the play loop).
    return chosen, {tick: [runner.simulate_batch([scenario], np.asarray(theta), config, tick=tick)[0]
                           for scenario in chosen] for tick in runner.TICKS}


def _scores(scenario, trajectory) -> dict:
    return suite.summarize(scenario, trajectory)


@pytest.mark.slow
def test_the_numba_and_jax_ticks_score_the_shipped_policy_alike(runs):
    chosen, trajectories = runs
    for i, scenario in enumerate(chosen):
        ours, reference = _scores(scenario, trajectories["numba"][i]), _scores(scenario, trajectories["jax"][i])
        assert ours["fell"] == reference["fell"] is False, scenario.name
        assert ours["survived_s"] == reference["survived_s"] == scenario.duration_s
        assert abs(ours["num_steps"] - reference["num_steps"]) <= 1
    fixed = [_scores(chosen[0], trajectories[tick][0])["tracking_error"] for tick in runner.TICKS]
    for axis in ("vx_mps", "vy_mps"):
        assert abs(fixed[0][axis] - fixed[1][axis]) < TRACKING_TOLERANCE_MPS, (axis, fixed)


def test_varying_speed_agrees_within_the_issues_bound(runs):
    """The 30-s staircase: the two ticks' pelvis paths agree to 1e-5 m over the first 10 s and may part by float32
    against float64 controller arithmetic after (by 5 mm at most); the scores agree
    within the evaluation issue's 0.005 m/s over the whole 30 s."""
    chosen, trajectories = runs
    scenario = chosen[1]
    ours, reference = trajectories["numba"][1], trajectories["jax"][1]
    early = ours.t < PATHS_AGREE_S
    np.testing.assert_allclose(ours.pelvis_pos[early], reference.pelvis_pos[early], atol=1e-5)
    np.testing.assert_allclose(ours.pelvis_pos, reference.pelvis_pos, atol=5e-3)
    whole = [_scores(scenario, t)["tracking_error"] for t in (ours, reference)]
    assert whole[0]["num_steps"] >= 80
    for axis in ("vx_mps", "vy_mps"):
        assert abs(whole[0][axis] - whole[1][axis]) < TRACKING_TOLERANCE_MPS, (axis, whole)


def test_the_recorded_trajectories_hold_the_same_samples(runs):
    """Same ticks, schedules and controller state on both; the pelvis paths part by float32 rounding only
    (the numba tick computes in float64) over the first seconds."""
    chosen, trajectories = runs
    for i, scenario in enumerate(chosen):
        ours, reference = trajectories["numba"][i], trajectories["jax"][i]
        assert len(ours) == len(reference) == scenarios.num_ticks(scenario.duration_s, scenarios.PAPER_CONTROL_DT_S)
        np.testing.assert_array_equal(ours.t, reference.t)
        np.testing.assert_allclose(ours.cmd, reference.cmd, atol=1e-6)
        early = ours.t < 2.0
        np.testing.assert_array_equal(ours.stance[early], reference.stance[early])
        np.testing.assert_allclose(ours.pelvis_pos[early], reference.pelvis_pos[early], atol=1e-4)
        np.testing.assert_allclose(ours.joint_q[early], reference.joint_q[early], atol=1e-3)
    commands = trajectories["numba"][1].cmd
    assert {tuple(np.round(c, 3)) for c in commands} == {(c.vx, c.vy, c.yaw_rate) for c in chosen[1].commands}
    np.testing.assert_array_equal(trajectories["numba"][2].cmd[:, 2], np.float32(0.3))
    turned = [np.unwrap(trajectories[tick][2].rpy[:, 2])[-1] for tick in runner.TICKS]
    assert turned[0] == pytest.approx(turned[1], abs=1e-4) and turned[0] > 0.1, turned  # it turned, alike on both
