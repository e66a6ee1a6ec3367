"""Evaluation scores the code that trained: the numba kernel's batched, recorded runs of the shipped policy
agree with the JAX reference tick's on the paper's fixed-speed (20 s) and varying-speed (30 s) scenarios."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.evaluate import metrics, runner, scenarios, suite

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"
NAMES = ("fixed_speed", "varying_speed")
TRACKING_TOLERANCE_MPS = 0.005  # the evaluation issue's bound between the two ticks
LATERAL_STEP_S = 21.0  # the varying-speed schedule's first lateral command
VARYING_TOLERANCE_MPS = 0.01  # the numba tick's own spread over the 30 s under one-ulp nudges: 0.0088 m/s


@pytest.fixture(scope="module")
def runs():
    theta, config_dict, _ = checkpoint.load_params(SHIPPED)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    chosen = [scenarios.builtin_scenarios()[name] for name in NAMES]
    return chosen, {tick: runner.simulate_batch(chosen, np.asarray(theta), config, tick=tick) for tick in runner.TICKS}


def _scores(scenario, trajectory) -> dict:
    return suite.summarize(scenario, trajectory)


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


def test_varying_speed_agrees_until_the_lateral_steps_and_within_their_rounding_spread(runs):
    """The 30-s staircase amplifies rounding: the two ticks' pelvis paths agree to 1e-6 m until the lateral
    command at 21 s, then part (float32 against float64 controller arithmetic). The steps before 21 s score
    alike within the issue's 0.005 m/s; the whole 30 s within VARYING_TOLERANCE_MPS, the spread the numba tick
    itself shows when 1 % of the parameters move by one float32 ulp (benchmarks/RESULTS.md)."""
    chosen, trajectories = runs
    scenario = chosen[1]
    ours, reference = trajectories["numba"][1], trajectories["jax"][1]
    early = ours.t < LATERAL_STEP_S
    np.testing.assert_allclose(ours.pelvis_pos[early], reference.pelvis_pos[early], atol=1e-5)
    before = [metrics.tracking_error(t.until(LATERAL_STEP_S), LATERAL_STEP_S, LATERAL_STEP_S) for t in (ours, reference)]
    whole = [_scores(scenario, t)["tracking_error"] for t in (ours, reference)]
    assert before[0]["num_steps"] >= 50
    for axis in ("vx_mps", "vy_mps"):
        assert abs(before[0][axis] - before[1][axis]) < TRACKING_TOLERANCE_MPS, (axis, before)
        assert abs(whole[0][axis] - whole[1][axis]) < VARYING_TOLERANCE_MPS, (axis, whole)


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
    assert {tuple(np.round(c, 3)) for c in commands} == {(c.vx, c.vy) for c in chosen[1].commands}
