"""The evaluation runner on the real robot: the built-in suite on an untrained policy, another MJCF, the
return map's state mapping, and the recorded trajectory against the simulation."""

from __future__ import annotations

import csv
import json

import jax
import numpy as np
import pytest


from hzd_mjx import checkpoint, config as config_lib
from hzd_mjx.evaluate import cli, runner, suite
from hzd_mjx.evaluate.scenarios import Command, Push, Scenario
from hzd_mjx.hzd import symmetry
from hzd_mjx.evaluate.trajectory import CSV_COLUMNS
from hzd_mjx.hzd.policy import make_policy
from hzd_mjx.robot import cassie


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """A checkpoint of an untrained (random) policy, trained with the smoke preset's settings."""
    config = config_lib.load_config("smoke")
    theta = np.asarray(make_policy(config.policy).init(jax.random.PRNGKey(0)))
    run_dir = tmp_path_factory.mktemp("untrained")
    checkpoint.CheckpointManager(run_dir).save(0, None, theta, config_lib.to_dict(config), {"best_return": 0.0})
    return run_dir, theta, config


@pytest.mark.slow
def test_builtin_suite_on_an_untrained_policy(untrained, tmp_path, capsys):
    run_dir, _, _ = untrained
    out = tmp_path / "eval"
    status = cli.main(["--checkpoint", str(run_dir), "--out", str(out), "--no-progress"])
    report = json.loads((out / "report.json").read_text())
    scenarios = report["scenarios"]
    assert {"fixed_speed", "varying_speed", "speed_vx_+0.5", "push_forward_25N_vx_+0.0"} <= set(scenarios)
    for name, entry in scenarios.items():
        # A random policy cannot walk: it is reported falling, early.
        assert entry["fell"] is True and entry["survived_s"] < 5.0, (name, entry)
        with open(out / f"{name}.csv") as handle:
            rows = list(csv.reader(handle))
        assert tuple(rows[0]) == CSV_COLUMNS
        fell = [float(r[-1]) for r in rows[1:]]
        assert fell[-1] == 1.0 and fell[0] == 0.0
        times = np.array([float(r[0]) for r in rows[1:]])
        assert np.all(np.diff(times) <= 0.005 + 1e-9)  # >= 200 Hz
    assert list(out.glob("*.png"))
    assert set(report["max_push_N"]) == {"forward", "backward", "left", "right"}
    assert status in (0, 1)  # the Floquet analysis of a gait that falls reports an error entry
    assert report["run"]["tick"] == "numba" and report["eval"]["tick"] == "numba"
    assert report["run"]["batches"]["scenarios"] == [len(scenarios)] and report["run"]["wall_s"] > 0


def test_trajectory_records_schedules_and_steps(untrained):
    """The runner's trajectory holds the scenario's commands and pushes, the controller's stance and phase,
    and a continuous pelvis path starting at the standing keyframe."""
    _, theta, config = untrained
    config = suite.eval_config(config)
    scenario = Scenario("short", 0.5, (Command(0.0, 0.3, 0.0), Command(0.2, -0.2, 0.1)),
                        (Push(0.1, 0.05, (30.0, 0.0, 0.0)),))
    traj = runner.simulate(scenario, theta, config)
    assert len(traj) == 500 and not traj.fell.any()
    np.testing.assert_allclose(traj.t[:3], [0.0, 0.001, 0.002])
    assert traj.force[120, 0] == 30.0 and traj.force[160, 0] == 0.0
    np.testing.assert_allclose(traj.cmd[100], [0.3, 0.0, 0.0])
    np.testing.assert_allclose(traj.cmd[300], [-0.2, 0.1, 0.0], atol=1e-7)
    np.testing.assert_allclose(traj.pelvis_pos[0, 2], cassie.STANDING_PELVIS_HEIGHT_M, atol=1e-6)
    assert np.all(np.abs(np.diff(traj.pelvis_pos, axis=0)).max(axis=0) < 0.01)  # continuous at 1 kHz
    # Right stance first, the legs swap at t_step = 0.35 s, and the phase restarts there.
    assert traj.stance[0] == symmetry.RIGHT and traj.stance[-1] == symmetry.LEFT
    swap = int(np.flatnonzero(np.diff(traj.stance))[0]) + 1
    assert abs(traj.t[swap] - config.controller.step_time_s) < 1.5e-3
    assert traj.phase[swap] < 0.01 and traj.phase[swap - 1] > 0.99
    assert traj.phase.min() >= 0 and traj.phase.max() < 1


def test_the_stride_map_of_a_falling_gait_says_so(untrained):
    from hzd_mjx.evaluate import stability

    _, theta, config = untrained
    with pytest.raises(RuntimeError, match="fell"):
        stability.walk_to_section(theta, suite.eval_config(config), settle_s=2.0)


def test_step_begins_finds_the_right_stance_steps(untrained):
    """`runner.step_begins` on a recording: the ticks where the controller starts a right-stance step, after
    a given time, are those where its step start time is the tick's own."""
    _, theta, config = untrained
    config = suite.eval_config(config)
    recording = runner.record_scenarios([Scenario("short", 1.0, (Command(0.0, 0.0, 0.0),))], theta, config)[0]
    found = runner.step_begins(recording, config.env.control_dt_s, symmetry.RIGHT)
    assert found[0] == 0 and np.all(recording.stance[found] == symmetry.RIGHT)
    assert np.allclose(recording.t[found], recording.step_start_s[found], atol=5e-4)
    later = runner.step_begins(recording, config.env.control_dt_s, symmetry.RIGHT, after_s=0.1)
    assert 0 not in later and set(later) <= set(found)


def test_model_xml_runs_on_the_reference_mjcf(untrained, tmp_path, reference_model_path):
    run_dir, _, _ = untrained
    out = tmp_path / "ref"
    status = cli.main(["--checkpoint", str(run_dir), "--out", str(out), "--scenario", "fixed_speed",
                       "--model-xml", str(reference_model_path), "--no-progress"])
    assert status == 0
    entry = json.loads((out / "report.json").read_text())["scenarios"]["fixed_speed"]
    assert entry["survived_s"] > 0.2


@pytest.mark.slow
def test_the_python_api_returns_the_report_without_files(untrained, tmp_path, monkeypatch):
    """`suite.evaluate`: the numba kernel's batches by default, a report dict, no files; the JAX tick on request,
    which refuses the Floquet analysis."""
    _, theta, config = untrained
    monkeypatch.chdir(tmp_path)
    chosen = [Scenario("walk_short", 0.6, (Command(0.0, 0.3, 0.0),)),
              Scenario("push_short", 0.4, (Command(0.0, 0.0, 0.0),), (Push(0.1, 0.05, (40.0, 0.0, 0.0)),))]
    report = suite.evaluate(theta, config, chosen)
    assert list(tmp_path.iterdir()) == []
    assert report["run"]["tick"] == "numba" and report["run"]["batches"]["scenarios"] == [2]
    assert report["run"]["wall_s"] > 0 and report["max_push_N"] is None
    assert set(report["scenarios"]) == {"walk_short", "push_short"}
    assert "csv" not in report["scenarios"]["walk_short"]
    reference = suite.evaluate(theta, config, chosen, tick="jax")
    assert reference["run"]["tick"] == "jax"
    for name, entry in report["scenarios"].items():
        assert entry["fell"] == reference["scenarios"][name]["fell"]
        assert abs(entry["survived_s"] - reference["scenarios"][name]["survived_s"]) <= 0.002
    refused = suite.evaluate(theta, config, chosen[:1], analyses={"floquet"}, tick="jax")
    assert "numba tick" in refused["errors"]["floquet"]
    with pytest.raises(ValueError, match="unknown analyses"):
        suite.evaluate(theta, config, chosen, analyses={"floquet", "pushes"})
