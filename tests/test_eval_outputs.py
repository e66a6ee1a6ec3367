"""Evaluation outputs on synthetic trajectories: CSV, metrics with known answers, figures, the
suite's report.json, video, and the CLI's error paths.

The synthetic robot walks with 0.35-s steps; its pelvis velocity is the command plus a known bias
plus sway, and it falls when pushed harder than PUSH_LIMIT_N; its Floquet multipliers are MULTIPLIERS.
It stands in for the simulation through the runner's public functions (`synthetic` fixture).
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from hzd_mjx import config as config_lib
from hzd_mjx.evaluate import cli, metrics, plots, scenarios, suite
from hzd_mjx.evaluate.trajectory import CSV_COLUMNS, Trajectory, csv_rows, read_csv, write_csv
from hzd_mjx.robot import names

STEP_S = 0.35
BIAS_VX, SWAY_VY = 0.05, 0.05  # vx = cmd + bias + sine over one step; vy = cmd + sine over two steps
BIAS_YAW_RATE = 0.02  # rad/s, the yaw rate beyond the command's where a test asks for it
PUSH_LIMIT_N = 37.3
MULTIPLIERS = np.array([0.7, -0.45, 0.2])


def _schedules(scenario, dt):
    """(t (T,), cmd (T, 3), force (T, 3)): the scenario's command and push force at every tick of dt seconds."""
    count = scenarios.num_ticks(scenario.duration_s, dt)
    first = lambda t: int(np.ceil(t / dt - 1e-6))  # noqa: E731 -- the first tick at or after t
    t, cmd, force = np.arange(count) * dt, np.zeros((count, 3)), np.zeros((count, 3))
    for command in scenario.commands:
        cmd[first(command.t):] = (command.vx, command.vy, command.yaw_rate)
    for push in scenario.pushes:
        force[first(push.t):first(push.t + push.duration_s)] += push.force_N
    return t, cmd, force


def synthetic_gait(scenario, dt=0.001, asymmetry=0.0, fall_at=None, yaw_rate_bias=0.0):
    """A Trajectory of an ideal walker following `scenario`: per-step mean vx = cmd + BIAS_VX, per-step
    mean vy = cmd +- 2 SWAY_VY / pi (alternating), joints mirrored between the legs one step apart
    (the right leg's amplitude scaled by 1 + asymmetry), the yaw turning at the command's yaw rate plus
    yaw_rate_bias (wrapped; world-frame velocities that do not turn with it)."""
    t, cmd, force = _schedules(scenario, dt)
    step_index = np.floor(t / STEP_S + 1e-9).astype(int)
    stance = (step_index + 1) % 2
    phase = (t - step_index * STEP_S) / STEP_S
    vel = np.column_stack([cmd[:, 0] + BIAS_VX + 0.1 * np.sin(2 * np.pi * t / STEP_S),
                           cmd[:, 1] + SWAY_VY * np.sin(np.pi * t / STEP_S),
                           0.02 * np.cos(2 * np.pi * t / STEP_S)])
    pos = np.cumsum(vel, axis=0) * dt + [0.0, 0.0, 0.95]
    yaw = np.angle(np.exp(1j * (np.cumsum(cmd[:, 2]) * dt + yaw_rate_bias * t)))  # wrapped, as the robot measures it
    rpy = np.column_stack([0.02 * np.sin(np.pi * t / STEP_S), 0.01 * np.cos(2 * np.pi * t / STEP_S), yaw])
    joint_q = np.zeros((len(t), len(names.JOINTS)))
    joint_dq = np.zeros_like(joint_q)
    w = np.pi / STEP_S  # gait (two-step) frequency
    for k, (joint, amplitude, offset) in enumerate((("hip-roll", 0.05, 0.3), ("hip-pitch", 0.4, 1.0), ("knee", 0.3, 2.0))):
        sign = metrics.MIRROR_SIGN[joint]
        left, right = names.JOINTS.index(f"left-{joint}"), names.JOINTS.index(f"right-{joint}")
        joint_q[:, left] = amplitude * np.sin(w * t + offset) + 0.1 * amplitude * np.sin(2 * w * t)
        joint_dq[:, left] = amplitude * w * np.cos(w * t + offset) + 0.2 * amplitude * w * np.cos(2 * w * t)
        ts = t - STEP_S
        joint_q[:, right] = sign * (1 + asymmetry) * (amplitude * np.sin(w * ts + offset) + 0.1 * amplitude * np.sin(2 * w * ts))
        joint_dq[:, right] = sign * (1 + asymmetry) * (amplitude * w * np.cos(w * ts + offset) + 0.2 * amplitude * w * np.cos(2 * w * ts))
    fell = np.zeros(len(t), bool) if fall_at is None else t >= fall_at
    traj = Trajectory(t=t, cmd=cmd, pelvis_pos=pos, pelvis_vel=vel, rpy=rpy, force=force, fell=fell,
                      joint_q=joint_q, joint_dq=joint_dq, stance=stance, phase=phase)
    return traj if fall_at is None else traj.until(fall_at + 0.1)  # the runner stops soon after a fall


def fake_simulate(scenario, theta, config, model=None, record_qpos=False):
    """The runner's interface on the synthetic walker: falls 0.5 s after a push above PUSH_LIMIT_N."""
    assert config.env.physics_dt_s == (scenario.dt or scenarios.PAPER_PHYSICS_DT_S)
    assert config.env.control_dt_s == scenarios.PAPER_CONTROL_DT_S and config.env.model_variant == "full"
    assert theta.shape == (5,)
    strongest = max((np.linalg.norm(p.force_N) for p in scenario.pushes), default=0.0)
    fall_at = scenario.pushes[0].t + 0.5 if strongest > PUSH_LIMIT_N else None
    traj = synthetic_gait(scenario, fall_at=fall_at)
    if not record_qpos:
        return traj
    from hzd_mjx.robot.cassie import make_model, standing_qpos

    qpos = np.tile(standing_qpos(make_model("full")), (len(traj), 1))
    qpos[:, :2] = traj.pelvis_pos[:, :2]
    return Trajectory(**{**traj.__dict__, "qpos": qpos})


def fake_simulate_batch(chosen, theta, config, model=None, record_qpos=False, num_threads=0, tick="numba",
                        models=None, episode_values=None):
    """`runner.simulate_batch` on the synthetic walker."""
    return [fake_simulate(scenario, theta, config, model, record_qpos) for scenario in chosen]


def fake_survives_batch(chosen, theta, config, model=None, num_threads=0, tick="numba"):
    """`runner.survives_batch` on the synthetic walker."""
    return np.array([not np.any(fake_simulate(scenario, theta, config, model).fell) for scenario in chosen])


def fake_analyze(theta, config, model=None, speed=0.5, eps=2e-3, num_threads=0):
    """`stability.analyze` of a gait whose multipliers are MULTIPLIERS."""
    multipliers = [[float(v), 0.0] for v in sorted(MULTIPLIERS, key=abs, reverse=True)]
    entry = {"speed": speed, "multipliers": multipliers, "max_abs": 0.7, "stable": True, "residual": 0.0}
    return {"method": "full_state", "speed": speed, "eps": eps, "speeds": {f"{speed:g}": entry},
            "max_abs": 0.7, "stable": True, "multipliers": multipliers, "residual": 0.0,
            "data_driven": {}}


def use_synthetic_walker(setattr_fn=setattr):
    """The runner's simulations and the stability analysis replaced by the synthetic walker's."""
    from hzd_mjx.evaluate import runner, stability

    setattr_fn(runner, "simulate_batch", fake_simulate_batch)
    setattr_fn(runner, "survives_batch", fake_survives_batch)
    setattr_fn(stability, "analyze", fake_analyze)


@pytest.fixture
def synthetic(monkeypatch):
    use_synthetic_walker(monkeypatch.setattr)


def _context(out_dir, **changes):
    base = dict(theta=np.arange(5.0), config=suite.eval_config(config_lib.Config()), out_dir=str(out_dir))
    base.update(changes)
    return suite.EvalContext(**base)


# ---------------------------------------------------------------------------------------------
# Trajectory, CSV, metrics.


def test_trajectory_checks_shapes():
    traj = synthetic_gait(scenarios.builtin_scenarios()["fixed_speed"])
    fields = {f: getattr(traj, f) for f in ("t", "cmd", "pelvis_pos", "pelvis_vel", "rpy", "force", "fell",
                                              "joint_q", "joint_dq", "stance", "phase")}
    with pytest.raises(ValueError, match="Trajectory.joint_q"):
        Trajectory(**dict(fields, joint_q=traj.joint_q[:, :10]))
    with pytest.raises(ValueError, match="Trajectory.fell"):
        Trajectory(**dict(fields, fell=traj.fell[:-1]))
    assert traj.rate_hz == pytest.approx(1000.0)
    assert len(traj.every(10)) == len(traj) // 10


def test_csv_has_exactly_the_columns(tmp_path):
    scenario = scenarios.builtin_scenarios()["push_forward_25N_vx_+0.5"]
    traj = synthetic_gait(scenario, fall_at=6.0)
    path = write_csv(traj, tmp_path / "run.csv", rate_hz=200)
    lines = path.read_text().splitlines()
    assert lines[0] == "t,cmd_vx,cmd_vy,cmd_yaw_rate,cmd_heading,x,y,z,vx,vy,roll,pitch,yaw,fx,fy,fz,fell"
    assert tuple(lines[0].split(",")) == CSV_COLUMNS
    table = read_csv(path)
    strided = int(np.ceil(len(traj) / 5))  # every 5th sample, plus the last one when the stride skips it
    assert len(table["t"]) == len(lines) - 1 == strided + (1 if (len(traj) - 1) % 5 else 0)
    assert table["t"][-1] == pytest.approx(traj.t[-1])
    assert np.all(np.diff(table["t"][:strided]) == pytest.approx(0.005))  # 200 Hz
    np.testing.assert_allclose(table["vx"][:strided], traj.pelvis_vel[::5, 0], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(table["yaw"][:strided], traj.rpy[::5, 2], atol=1e-7)
    assert set(np.unique(table["fell"])) == {0.0, 1.0} and table["t"][np.argmax(table["fell"])] == pytest.approx(6.0)
    assert table["fx"].max() == 25.0 and np.count_nonzero(table["fx"]) == 20  # 0.1 s at 200 Hz
    assert {line.rsplit(",", 1)[1] for line in lines[1:]} == {"0", "1"}
    with pytest.raises(ValueError, match=">= 100 Hz"):
        write_csv(traj, tmp_path / "slow.csv", rate_hz=50)
    with pytest.raises(ValueError, match="sampled at 50 Hz"):
        write_csv(traj.every(20), tmp_path / "coarse.csv")


def test_per_step_velocity_and_tracking_error_known_answers():
    scenario = scenarios.builtin_scenarios()["speed_vx_+0.5"]
    traj = synthetic_gait(scenario)
    steps = metrics.per_step_velocity(traj)
    # Complete steps only: 15 s / 0.35 s = 42.9, so 42 boundaries and 41 complete steps.
    assert len(steps.t_start) == 41
    np.testing.assert_allclose(np.diff(steps.t_start), STEP_S, atol=1.5e-3)
    np.testing.assert_allclose(steps.v[:, 0], 0.5 + BIAS_VX, atol=1e-3)
    np.testing.assert_allclose(np.abs(steps.v[:, 1]), 2 * SWAY_VY / np.pi, atol=1e-3)
    error = metrics.tracking_error(traj, scenario.tracking_window_s, scenario.duration_s)
    assert error["vx_mps"] == pytest.approx(BIAS_VX, abs=1e-3)
    # Averaged per step the sway leaves 2A/pi; averaged per sample it would be 2A/pi as well only by
    # accident, so check the per-sample value differs (the metric really averages per step).
    assert error["vy_mps"] == pytest.approx(2 * SWAY_VY / np.pi, abs=1e-3)
    assert np.mean(np.abs(traj.pelvis_vel[-10000:, 0] - 0.5)) > BIAS_VX + 0.01
    assert error["window_s"] == 10.0 and 27 <= error["num_steps"] <= 29
    assert error["yaw_rate_radps"] == pytest.approx(0.0, abs=1e-9)


def test_yaw_rate_tracking_error_unwraps_the_yaw():
    """Turning in place at 0.5 rad/s for 15 s (more than a turn, the measured yaw wrapping at +-pi): per step the
    unwrapped yaw change over its duration is the command's rate plus the walker's bias; the CSV holds the
    commanded yaw rate and its integral."""
    scenario = scenarios.extended_scenarios()["turn_in_place_+0.5"]
    traj = synthetic_gait(scenario, yaw_rate_bias=BIAS_YAW_RATE)
    assert np.ptp(traj.rpy[:, 2]) > 6.0  # it wrapped
    steps = metrics.per_step_velocity(traj)
    np.testing.assert_allclose(steps.yaw_rate, 0.5 + BIAS_YAW_RATE, atol=1e-6)
    np.testing.assert_allclose(steps.cmd[:, 2], 0.5)
    error = metrics.tracking_error(traj, scenario.tracking_window_s, scenario.duration_s)
    assert error["yaw_rate_radps"] == pytest.approx(BIAS_YAW_RATE, abs=1e-6)
    rows = csv_rows(traj, 200.0)
    assert rows.shape[1] == len(CSV_COLUMNS)
    columns = {name: rows[:, i] for i, name in enumerate(CSV_COLUMNS)}
    np.testing.assert_allclose(columns["cmd_yaw_rate"], 0.5)
    np.testing.assert_allclose(columns["cmd_heading"], 0.5 * columns["t"], atol=1e-9)


def test_heading_frame_rotation():
    scenario = scenarios.builtin_scenarios()["speed_vx_+0.5"]
    traj = synthetic_gait(scenario)
    yaw = np.pi / 2  # robot turned to face +y, walking along +y in the world
    rotated = Trajectory(**{**traj.__dict__,
                            "pelvis_vel": np.column_stack([-traj.pelvis_vel[:, 1], traj.pelvis_vel[:, 0], traj.pelvis_vel[:, 2]]),
                            "rpy": np.column_stack([traj.rpy[:, :2], np.full(len(traj), yaw)])})
    np.testing.assert_allclose(metrics.heading_velocity(rotated), traj.pelvis_vel[:, :2], atol=1e-12)


def test_fall_ends_the_scores():
    scenario = scenarios.builtin_scenarios()["speed_vx_+0.5"]
    traj = synthetic_gait(scenario, fall_at=7.0)
    assert metrics.survived_s(traj, scenario.duration_s) == pytest.approx(7.0)
    assert metrics.survived_s(synthetic_gait(scenario), scenario.duration_s) == 15.0
    steps = metrics.per_step_velocity(traj)
    assert steps.t_end.max() <= 7.0
    error = metrics.tracking_error(traj, 5.0, scenario.duration_s)  # window 10..15 s: nothing left
    assert error["num_steps"] == 0 and error["vx_mps"] is None


def test_symmetry_measure():
    scenario = scenarios.builtin_scenarios()["fixed_speed"]
    symmetric = metrics.symmetry(synthetic_gait(scenario), settle_s=10.0)
    assert symmetric["num_step_pairs"] >= 12
    assert symmetric["mean"] < 1e-3 and all(v < 1e-3 for v in symmetric["per_joint"].values())
    delta = 0.1
    skewed = metrics.symmetry(synthetic_gait(scenario, asymmetry=delta), settle_s=10.0)
    # The error is delta * orbit; the pooled spread is (1 + (1 + delta)^2) / 2 times the orbit's.
    expected = delta / np.sqrt((1 + (1 + delta) ** 2) / 2)
    for value in skewed["per_joint"].values():
        assert value == pytest.approx(expected, rel=0.02)
    # Hip roll un-mirrored (no sign flip) would be badly asymmetric: the sign convention matters.
    traj = synthetic_gait(scenario)
    right_roll = names.JOINTS.index("right-hip-roll")
    traj.joint_q[:, right_roll] *= -1
    traj.joint_dq[:, right_roll] *= -1
    assert metrics.symmetry(traj, settle_s=10.0)["per_joint"]["hip-roll"] > 1.0


def test_limit_cycle_arrays():
    traj = synthetic_gait(scenarios.builtin_scenarios()["fixed_speed"])
    cycles = metrics.limit_cycle(traj, settle_s=10.0)
    assert set(cycles) == {"hip-roll", "hip-pitch", "knee"}
    q, dq = cycles["knee"]["right"]
    assert len(q) == len(dq) == 10000
    np.testing.assert_array_equal(q, traj.joint_q[10000:, names.JOINTS.index("right-knee")])


def _is_png(path):
    return path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000


def test_figures_are_written(tmp_path):
    traj = synthetic_gait(scenarios.builtin_scenarios()["push_backward_25N_vx_+0.8"], fall_at=8.0)
    assert _is_png(plots.plot_tracking(traj, tmp_path / "push.png", "push"))
    assert _is_png(plots.plot_tracking(synthetic_gait(scenarios.builtin_scenarios()["varying_speed"]), tmp_path / "vary.png"))
    assert _is_png(plots.plot_limit_cycles(metrics.limit_cycle(traj, 4.0), tmp_path / "cycles.png", "cycles"))
    assert _is_png(plots.plot_multipliers({"0.5": [[0.7, 0.0], [-0.45, 0.0], [0.2, 0.1]]}, tmp_path / "floquet.png"))
    search = {"forward": {"max_force_N": 40.0, "status": "found", "history": [[0.0, True], [80.0, False], [40.0, True]]},
              "left": {"max_force_N": None, "status": "low_fails", "history": [[0.0, False]]}}
    assert _is_png(plots.plot_push_search(search, tmp_path / "search.png"))


# ---------------------------------------------------------------------------------------------
# The suite.


def test_suite_report_on_the_synthetic_walker(tmp_path, synthetic):
    builtin = scenarios.builtin_scenarios()
    chosen = [builtin["speed_vx_+0.5"], builtin["push_forward_40N_vx_+0.5"]]
    tasks = suite.plan_tasks(chosen, {"push_search", "limit_cycle", "floquet"}, suite.EvalSettings(push_high_N=200.0))
    assert [suite.task_key(t) for t in tasks] == ["push_search/forward", "push_search/backward", "push_search/left",
                                                  "push_search/right", "floquet", "speed_vx_+0.5",
                                                  "push_forward_40N_vx_+0.5", "fixed_speed"]
    report = suite.run_suite(_context(tmp_path), tasks, header={"checkpoint": "x"}, progress=False)
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk == report and report["errors"] == {}
    for name in ("speed_vx_+0.5", "push_forward_40N_vx_+0.5", "fixed_speed"):
        entry = report["scenarios"][name]
        for key in ("fell", "survived_s", "tracking_error", "csv", "figure"):
            assert key in entry, (name, key)
        assert tuple((tmp_path / f"{name}.csv").read_text().split("\n", 1)[0].split(",")) == CSV_COLUMNS
        assert _is_png(tmp_path / f"{name}.png")
    speed = report["scenarios"]["speed_vx_+0.5"]
    assert speed["fell"] is False and speed["survived_s"] == 15.0
    assert speed["tracking_error"]["vx_mps"] == pytest.approx(BIAS_VX, abs=1e-3)
    push = report["scenarios"]["push_forward_40N_vx_+0.5"]  # 40 N > PUSH_LIMIT_N: falls at 2.5 s
    assert push["fell"] is True and push["survived_s"] == pytest.approx(2.5)
    for direction in ("forward", "backward", "left", "right"):
        assert PUSH_LIMIT_N - 1.0 < report["max_push_N"][direction] <= PUSH_LIMIT_N
        assert report["push_search"][direction]["status"] == "found"
    assert report["floquet_max_abs"] == pytest.approx(0.7, abs=1e-6)
    np.testing.assert_allclose(sorted(re for re, _ in report["floquet_multipliers"]), sorted(MULTIPLIERS), atol=1e-6)
    assert report["symmetry"]["mean"] < 1e-3
    assert report["limit_cycle"]["scenario"] == "fixed_speed"
    for figure in ("limit_cycles.png", "floquet.png", "push_search.png"):
        assert _is_png(tmp_path / figure)


def _conforms(entry: dict, kind) -> bool:
    """Whether entry has every required key of the TypedDict `kind` and no key it does not name."""
    return kind.__required_keys__ <= set(entry) <= kind.__required_keys__ | kind.__optional_keys__


def test_report_entries_keep_the_schemas_names(tmp_path, synthetic):
    """Every entry of report.json is its `schema` type: the keys named where the entries are computed."""
    from hzd_mjx.evaluate import schema

    builtin = scenarios.builtin_scenarios()
    tasks = suite.plan_tasks([builtin["speed_vx_+0.5"]], {"push_search", "limit_cycle", "floquet"},
                             suite.EvalSettings(push_high_N=100.0, push_tol_N=5.0))
    report = suite.run_suite(_context(tmp_path), tasks, progress=False)
    assert report["errors"] == {}
    assert _conforms({k: v for k, v in report.items() if k in schema.Report.__annotations__}, schema.Report)
    for entry in report["scenarios"].values():
        assert _conforms(entry, schema.ScenarioEntry) and _conforms(entry["tracking_error"], schema.TrackingError)
    assert _conforms(report["scenarios"]["fixed_speed"]["limit_cycle"], schema.LimitCycle)
    assert _conforms(report["symmetry"], schema.Symmetry)
    assert all(_conforms(entry, schema.PushSearchEntry) for entry in report["push_search"].values())
    assert _conforms(report["floquet"], schema.FloquetEntry)
    assert report["floquet_max_abs"] == report["floquet"]["max_abs"]


def test_suite_batches_by_physics_step_and_task_errors(tmp_path, synthetic):
    builtin = scenarios.builtin_scenarios()
    fine_dt = scenarios.parse_scenario(dict(builtin["speed_vy_+0.3"].to_dict(), name="odd_dt", dt=0.00025))
    tasks = suite.plan_tasks([builtin["speed_vy_+0.3"], fine_dt], set())
    report = suite.run_suite(_context(tmp_path), tasks, progress=False)
    assert report["run"]["batches"]["scenarios"] == [1, 1]
    assert report["scenarios"]["speed_vy_+0.3"]["tracking_error"]["vy_mps"] == pytest.approx(2 * SWAY_VY / np.pi, abs=1e-3)
    # The fake asserts that the scenario's dt reached the config.
    assert report["errors"] == {} and report["scenarios"]["odd_dt"]["fell"] is False
    assert report["max_push_N"] is None and report["floquet_max_abs"] is None and report["symmetry"] is None
    failing = suite.run_suite(_context(tmp_path / "f", model_xml="/nonexistent.xml"),
                              [suite.ScenarioTask(builtin["speed_vy_+0.3"])], progress=False)
    assert list(failing["errors"]) == ["speed_vy_+0.3"] and "\n" not in failing["errors"]["speed_vy_+0.3"]


def test_eval_config_drops_a_runs_stages_and_gates():
    """A checkpoint of a staged run carries its stages, whose episode lengths are training's: evaluation at
    other rates must neither check nor keep them (a gate of the recipe preset once failed on that)."""
    trained = config_lib.load_config("recipe")
    assert trained.train.stages and trained.train.stop_when == "paper_suite"
    assert max(config_lib.stage_config(trained, i).train.gate_every for i in range(len(trained.train.stages))) > 0
    evaluated = suite.eval_config(trained)
    assert evaluated.train.stages == () and evaluated.train.gate_every == 0 and evaluated.train.stop_when == "never"
    assert evaluated.env.physics_dt_s == scenarios.PAPER_PHYSICS_DT_S and evaluated.policy == trained.policy


def test_eval_config_forces_the_papers_rates():
    trained = config_lib.from_dict({"env": {"physics_dt_s": 0.002, "control_dt_s": 0.002, "episode_steps": 2500,
                                            "model_variant": "feet"}})
    evaluated = suite.eval_config(trained)
    assert (evaluated.env.physics_dt_s, evaluated.env.control_dt_s, evaluated.env.model_variant) == (0.0005, 0.001, "full")
    assert evaluated.env.episode_steps * evaluated.env.physics_dt_s == pytest.approx(5.0)
    assert evaluated.env.init_joint_noise_rad == 0.0 and evaluated.env.push_probability == 0.0
    assert evaluated.env.max_abs_angle_rad == trained.env.max_abs_angle_rad
    assert evaluated.reward == trained.reward and evaluated.es == trained.es


# ---------------------------------------------------------------------------------------------
# Video.


def _video_env(backend):
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    return env


VIDEO_SCRIPT = """
import sys, numpy as np, imageio.v2 as imageio, mujoco
from hzd_mjx.robot.cassie import make_model, standing_qpos
from hzd_mjx.evaluate.video import render_video
model = make_model("full")
qpos = np.tile(standing_qpos(model), (500, 1))
qpos[:, 0] = np.linspace(0.0, 0.5, 500)  # 0.5 s walking forward at 1 kHz
path = render_video(model, qpos, 1000.0, sys.argv[1], fps=30.0, width=320, height=240)
reader = imageio.get_reader(path)
frames = [frame for frame in reader]
print(len(frames), frames[0].shape, float(np.std(frames[0])))
"""

# The suite's video path: a 1-s scenario through run_suite with video on.
SUITE_VIDEO_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[2])
import test_eval_outputs as t
from hzd_mjx.evaluate import scenarios, suite
t.use_synthetic_walker()
short = scenarios.constant_speed("short_walk", 0.5, 0.0, 1.0)
report = suite.run_suite(t._context(sys.argv[1], video=True), [suite.ScenarioTask(short)], progress=False)
print(report["scenarios"]["short_walk"].get("video"), report["scenarios"]["short_walk"].get("video_error"))
"""


@pytest.mark.slow
def test_video_writes_an_mp4_of_cassie(tmp_path, monkeypatch):
    from hzd_mjx.evaluate.video import probe_backend

    monkeypatch.setenv("MUJOCO_GL", "egl")  # the probe runs in a child process
    problem = probe_backend()
    if problem is not None:
        pytest.skip(f"no OpenGL backend on this machine ({problem})")
    path = tmp_path / "cassie.mp4"
    done = subprocess.run([sys.executable, "-c", VIDEO_SCRIPT, str(path)], env=_video_env("egl"),
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    count, shape, spread = (done.stdout.strip().split(" ", 1)[0], done.stdout[done.stdout.index("("):done.stdout.index(")") + 1],
                            done.stdout.split()[-1])
    assert int(count) == 16  # 500 poses at 1 kHz, every 33rd: 0.5 s at 30 fps (a 16-frame MP4)
    assert shape == "(240, 320, 3)"
    assert float(spread) > 1.0  # not a blank image
    assert path.stat().st_size > 1000 and path.read_bytes()[4:8] == b"ftyp"
    done = subprocess.run([sys.executable, "-c", SUITE_VIDEO_SCRIPT, str(tmp_path / "suite"), str(pathlib.Path(__file__).parent)],
                          env=_video_env("egl"), capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["short_walk.mp4", "None"]
    assert (tmp_path / "suite" / "short_walk.mp4").stat().st_size > 1000


def test_broken_gl_backend_degrades_to_a_message(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "bogus")
    video, problem = cli.settle_gl(True)
    assert video is False
    assert problem.startswith("video: no OpenGL backend works (MUJOCO_GL='bogus'") and "\n" not in problem
    assert "libegl1 libgl1 libgles2" in problem
    assert os.environ["MUJOCO_GL"] == "disable"


# ---------------------------------------------------------------------------------------------
# The command line (no runner needed).


def _run_cli(capsys, argv):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.err.strip()


@pytest.fixture
def clean_gl(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)  # main sets it; restored afterwards


def test_cli_missing_checkpoint_is_one_line(capsys, tmp_path, clean_gl):
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert code == 2 and err == f"evaluate: error: --checkpoint: no such file or directory: {tmp_path / 'nope'}"
    code, err = _run_cli(capsys, ["--out", str(tmp_path / "o")])
    assert code == 2 and "\n" not in err and "--checkpoint PATH is required" in err
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path)])
    assert code == 2 and "\n" not in err and "--out DIR is required" in err


@pytest.mark.parametrize("argv, expected", [
    (["--jobs", "0"], "--jobs: must be >= 1"),
    (["--jobs", "two"], "argument --jobs: invalid int value"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    (["--csv-hz", "50"], "--csv-hz: must be >= 100"),
    (["--floquet-eps", "0"], "--floquet-eps: must be > 0"),
    (["--floquet-eps", "nan"], "--floquet-eps: must be a finite number, got nan"),
    (["--csv-hz", "nan"], "--csv-hz: must be a finite number, got nan"),
    (["--push-max-N", "inf"], "--push-max-N: must be a finite number, got inf"),
    (["--push-tol-N", "nan"], "--push-tol-N: must be a finite number, got nan"),
    (["--push-tol-N", "500"], "--push-tol-N: must be in (0, --push-max-N = 300)"),
    (["--push-probes", "0"], "--push-probes: must be >= 1"),
    (["--tick", "numpy"], "argument --tick: invalid choice: 'numpy'"),
    (["--tick", "jax"], "--tick jax: the floquet analysis needs --tick numba"),
    (["--floquet-refine", "3"], "unrecognized arguments: --floquet-refine 3"),
    (["--scenario", "fixed_sped"], "scenario fixed_sped: no such file, and not a built-in scenario"),
    (["--skip", "everything"], "--skip: 'everything' is neither a selected scenario nor an analysis"),
    (["--scenario", "fixed_speed", "fixed_speed"], "two scenarios are named 'fixed_speed'"),
    (["--scenario", "fixed_speed", "--skip", "fixed_speed"], "nothing left to run"),
])
def test_cli_bad_arguments_are_one_line(capsys, tmp_path, clean_gl, argv, expected):
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path), "--out", str(tmp_path / "o"), *argv])
    assert code == 2 and "\n" not in err and err.startswith("evaluate: error: ") and expected in err, err


def test_cli_bad_scenario_file_names_the_field(capsys, tmp_path, clean_gl):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "duration_s": -3, "commands": [{"t": 0, "vx": 0, "vy": 0}]}))
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path), "--out", str(tmp_path / "o"), "--scenario", str(bad)])
    assert code == 2 and err == f"evaluate: error: scenario {bad}: duration_s: must be > 0, got -3.0"


def test_cli_model_xml_errors(capsys, tmp_path, clean_gl):
    base = ["--checkpoint", str(tmp_path), "--out", str(tmp_path / "o"), "--scenario", "fixed_speed"]
    code, err = _run_cli(capsys, [*base, "--model-xml", str(tmp_path / "absent.xml")])
    assert code == 2 and "--model-xml: no such file" in err
    wrong = tmp_path / "ball.xml"
    wrong.write_text("<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>")
    code, err = _run_cli(capsys, [*base, "--model-xml", str(wrong)])
    assert code == 2 and "\n" not in err and "no joint named 'left-hip-roll'" in err
    garbage = tmp_path / "garbage.xml"
    garbage.write_text("<mujoco><worldbody>")
    code, err = _run_cli(capsys, [*base, "--model-xml", str(garbage)])
    assert code == 2 and "\n" not in err and "MuJoCo cannot load it" in err
    # A model that already has the servos (say, written with them): adding them again cannot compile; said
    # before any task runs.
    from hzd_mjx.robot import cassie

    with_servos = tmp_path / "with_servos.xml"
    with_servos.write_text(cassie.add_pd_actuators(cassie.make_spec("full", 0.0005)).to_xml())
    code, err = _run_cli(capsys, [*base, "--model-xml", str(with_servos)])
    assert code == 2 and "\n" not in err and "cannot add the PD servos: " in err and "repeated name" in err, err
    assert not (tmp_path / "o").exists()


def test_cli_unreadable_checkpoint_is_one_line(capsys, tmp_path, clean_gl):
    junk = tmp_path / "junk"
    junk.mkdir()
    code, err = _run_cli(capsys, ["--checkpoint", str(junk), "--out", str(tmp_path / "o"), "--scenario", "fixed_speed"])
    assert code == 2 and err.startswith(f"evaluate: error: --checkpoint {junk}: ") and "\n" not in err


def test_cli_plans():
    everything, analyses = cli.resolve_plan(None, [], quick=False)
    assert [s.name for s in everything] == list(scenarios.builtin_scenarios()) and analyses == {"push_search", "limit_cycle", "floquet"}
    quick, analyses = cli.resolve_plan(None, ["varying_speed"], quick=True)
    assert "varying_speed" not in [s.name for s in quick] and analyses == {"limit_cycle"}
    chosen, analyses = cli.resolve_plan(["speed_vx_+1.0", "floquet"], [], quick=False)
    assert [s.name for s in chosen] == ["speed_vx_+1.0"] and analyses == {"floquet"}
    grouped, analyses = cli.resolve_plan(["fixed_speed", "extended_commands"], ["speed_vx_+1.5"], quick=True)
    assert [s.name for s in grouped] == ["fixed_speed", *[n for n in scenarios.extended_scenarios() if n != "speed_vx_+1.5"]]
    assert analyses == set()
    tasks = suite.plan_tasks(*cli.resolve_plan(["limit_cycle"], [], quick=False))
    assert [suite.task_key(t) for t in tasks] == ["fixed_speed"] and tasks[0].limit_cycle


def test_cli_end_to_end_with_a_fake_runner(capsys, tmp_path, clean_gl, monkeypatch, synthetic):
    trained = config_lib.to_dict(config_lib.Config())
    monkeypatch.setattr(cli, "load_checkpoint", lambda path: (np.arange(5.0), config_lib.from_dict(trained), {"generation": 7}))
    out = tmp_path / "out"
    code = cli.main(["--checkpoint", str(tmp_path), "--out", str(out), "--scenario", "speed_vx_+0.5", "limit_cycle",
                     "--no-progress"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["metadata"] == {"generation": 7} and report["eval"]["physics_dt_s"] == 0.0005
    assert set(report["scenarios"]) == {"speed_vx_+0.5", "fixed_speed"} and report["symmetry"]["mean"] < 1e-3
    assert (out / "eval_config.yaml").is_file() and (out / "limit_cycles.png").is_file()
    assert pathlib.Path(out / "speed_vx_+0.5.csv").is_file()


def test_cli_reads_a_real_checkpoint(capsys, tmp_path, clean_gl, monkeypatch, synthetic):
    from hzd_mjx.checkpoint import CheckpointManager

    from hzd_mjx.hzd.policy import make_policy

    trained = config_lib.from_dict({"env": {"physics_dt_s": 0.001, "control_dt_s": 0.002, "episode_steps": 5000}})
    saved = np.arange(float(make_policy(trained.policy).num_params))  # the checkpoint must fit its config's policy
    CheckpointManager(tmp_path / "run").save(3, None, saved, config_lib.to_dict(trained), {"best_return": 1.5})
    seen = {}

    def recording_simulate(chosen, theta, config, model=None, record_qpos=False, **options):
        seen.update(theta=np.asarray(theta), env=config.env)
        return fake_simulate_batch(chosen, np.arange(5.0), config, model, record_qpos)

    from hzd_mjx.evaluate import runner

    monkeypatch.setattr(runner, "simulate_batch", recording_simulate)
    code = cli.main(["--checkpoint", str(tmp_path / "run"), "--out", str(tmp_path / "out"), "--scenario", "speed_vx_+0.0",
                     "--no-progress"])
    assert code == 0, capsys.readouterr().err
    np.testing.assert_array_equal(seen["theta"], saved)
    assert (seen["env"].physics_dt_s, seen["env"].control_dt_s, seen["env"].model_variant) == (0.0005, 0.001, "full")
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["metadata"]["best_return"] == 1.5 and report["metadata"]["generation"] == 3
    assert report["scenarios"]["speed_vx_+0.0"]["tracking_error"]["vx_mps"] == pytest.approx(BIAS_VX, abs=1e-3)


def test_a_failed_render_keeps_the_scores(tmp_path, monkeypatch, synthetic):
    from hzd_mjx.evaluate import video

    def no_gl(*args, **kwargs):
        raise video.RenderUnavailable("video: no OpenGL backend works (MUJOCO_GL='egl': test)")

    monkeypatch.setattr(video, "render_video", no_gl)
    short = scenarios.constant_speed("short_walk", 0.5, 0.0, 2.0)
    report = suite.run_suite(_context(tmp_path, video=True), [suite.ScenarioTask(short)], progress=False)
    entry = report["scenarios"]["short_walk"]
    assert report["errors"] == {} and entry["video"] is None and entry["video_error"].startswith("video: no OpenGL")
    assert entry["survived_s"] == 2.0 and (tmp_path / "short_walk.csv").is_file()


def test_an_interrupted_suite_keeps_its_finished_tasks_and_resume_completes_it(capsys, tmp_path, clean_gl,
                                                                                monkeypatch):
    """report.json holds every finished task while the suite runs (atomically rewritten); `--resume` runs only
    what is missing. The synthetic walker stands in for the simulation; the second batch (a scenario of
    another physics step) 'crashes' the run."""
    from hzd_mjx.evaluate import runner

    trained = config_lib.to_dict(config_lib.Config())
    monkeypatch.setattr(cli, "load_checkpoint", lambda path: (np.arange(5.0), config_lib.from_dict(trained), {}))
    fine = tmp_path / "fine.json"
    fine.write_text(json.dumps(dict(scenarios.builtin_scenarios()["speed_vx_+1.0"].to_dict(), name="fine", dt=0.00025)))
    calls = []

    def crashing_simulate(chosen, theta, config, model=None, record_qpos=False, **options):
        calls.append([s.name for s in chosen])
        if len(calls) == 2:
            raise KeyboardInterrupt  # as a Ctrl-C or a kill would end the run, mid-suite
        return fake_simulate_batch(chosen, theta, config, model, record_qpos)

    monkeypatch.setattr(runner, "simulate_batch", crashing_simulate)
    out = tmp_path / "out"
    argv = ["--checkpoint", str(tmp_path), "--out", str(out), "--scenario", "speed_vx_+0.5", str(fine), "--no-progress"]
    with pytest.raises(KeyboardInterrupt):
        cli.main(argv)
    partial = json.loads((out / "report.json").read_text())
    assert set(partial["scenarios"]) == {"speed_vx_+0.5"} and partial["pending"] == ["fine"]
    assert (out / "speed_vx_+0.5.csv").is_file() and not list(out.glob(".*partial"))
    seen = []

    def fake_simulate_counting(chosen, theta, config, model=None, record_qpos=False, **options):
        seen.extend(s.name for s in chosen)
        return fake_simulate_batch(chosen, theta, config, model, record_qpos)

    monkeypatch.setattr(runner, "simulate_batch", fake_simulate_counting)

    assert cli.main([*argv, "--resume"]) == 0
    assert seen == ["fine"]  # the finished scenario was not run again
    report = json.loads((out / "report.json").read_text())
    assert set(report["scenarios"]) == {"speed_vx_+0.5", "fine"} and report["pending"] == []
    assert report["run"]["resumed"] == ["speed_vx_+0.5"]
    assert report["scenarios"]["speed_vx_+0.5"] == partial["scenarios"]["speed_vx_+0.5"]
    # A report of another checkpoint is not resumed.
    capsys.readouterr()
    (tmp_path / "other").mkdir()
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path / "other"), "--out", str(out), "--resume",
                                  "--scenario", "speed_vx_+0.5"])
    assert code == 2 and "\n" not in err and "is the report of checkpoint" in err, err


def test_cli_refuses_an_out_it_cannot_write(capsys, tmp_path, clean_gl):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = _run_cli(capsys, ["--checkpoint", str(tmp_path), "--out", str(blocker / "eval"), "--scenario",
                                  "fixed_speed"])
    assert code == 2 and "\n" not in err and f"--out {blocker / 'eval'}: {blocker} is not a directory" in err
