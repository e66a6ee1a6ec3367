"""`python -m hzd_mjx.play`: the key function, the tick-by-tick loop against evaluation, the headless CLI."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from hzd_mjx.evaluate.scenarios import Command, Push, Scenario
from hzd_mjx.play import cli, keys

CHECKPOINT = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"


def test_velocity_keys_step_and_clamp_to_the_trained_ranges():
    state = keys.KeyState(vx_range=(-0.5, 1.0), vy_range=(-0.3, 0.3))
    state = keys.apply_key("w", keys.apply_key("up", state))
    assert (state.vx, state.vy) == (0.2, 0.0)
    state = keys.apply_key("a", keys.apply_key("left", keys.apply_key("right", keys.apply_key("left", state))))
    assert state.vy == 0.2
    for _ in range(20):
        state = keys.apply_key("up", keys.apply_key("d", state))
    assert (state.vx, state.vy) == (1.0, -0.3)
    for _ in range(20):
        state = keys.apply_key("s", state)
    assert state.vx == -0.5
    assert keys.apply_key("space", state) == keys.KeyState(vx_range=(-0.5, 1.0), vy_range=(-0.3, 0.3))
    assert keys.apply_key("space", keys.KeyState(vx_range=(0.2, 1.0))).vx == 0.2  # (0, 0) clamped into the range


def test_push_reset_and_unknown_keys():
    state = keys.KeyState()
    assert keys.apply_key("kp8", state).push_N == (40.0, 0.0, 0.0)
    assert keys.apply_key("7", state).push_N == (-40.0, 0.0, 0.0)
    assert keys.apply_key("kp4", state).push_N == (0.0, 40.0, 0.0)
    assert keys.apply_key("9", state).push_N == (0.0, -40.0, 0.0)
    assert keys.apply_key("r", state).reset and not state.reset
    assert keys.apply_key("x", state) is state
    assert [keys.key_name(c) for c in (87, 265, 32, 328, 56, 82, 81, 69, 88)] == ["w", "up", "space", "kp8", "8", "r", "q",
                                                                              "e", None]


def test_turn_keys_step_the_yaw_rate_within_half_a_radian_per_second():
    """Q turns left (counter-clockwise, + yaw rate), E right, 0.1 rad/s a press within +-0.5; space stops turning."""
    state = keys.apply_key("q", keys.apply_key("q", keys.KeyState()))
    assert state.yaw_rate == 0.2 and (state.vx, state.vy) == (0.0, 0.0)
    for _ in range(10):
        state = keys.apply_key("q", state)
    assert state.yaw_rate == 0.5
    for _ in range(20):
        state = keys.apply_key("e", state)
    assert state.yaw_rate == -0.5
    assert keys.apply_key("e", keys.apply_key("q", keys.KeyState())).yaw_rate == 0.0
    assert keys.apply_key("space", keys.apply_key("w", state)) == keys.KeyState()


@pytest.fixture(scope="module")
def policy():
    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import suite

    theta, config_dict, _ = checkpoint.load_params(CHECKPOINT)
    return theta, suite.eval_config(config_lib.from_dict(config_dict))


@pytest.mark.slow
def test_no_keys_gives_evaluations_trajectory(policy):
    from hzd_mjx.evaluate import runner
    from hzd_mjx.play import session

    theta, config = policy
    scenario = Scenario("parity", 1.5, (Command(0.0, 0.5, 0.0), Command(0.7, 0.8, 0.1)), (Push(1.0, 0.1, (25.0, 0.0, 0.0)),))
    expected = runner.simulate(scenario, theta, config, record_qpos=True)
    player = session.Player(theta, config, scenario, record=True, record_qpos=True)
    session.run_events(player, 1500)
    got = player.trajectory()
    for field in ("t", "cmd", "force", "fell", "stance", "phase", "qpos", "joint_dq"):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field), err_msg=field)


@pytest.mark.slow
def test_reset_key_and_falls_restart_the_robot(policy):
    from hzd_mjx.play import session

    theta, config = policy
    scenario = Scenario("shove", 2.0, (Command(0.0, 0.5, 0.0),), (Push(1.2, 0.3, (0.0, 800.0, 0.0)),))
    player = session.Player(theta, config, scenario, record=True)
    session.run_events(player, 2000, [(0.5, "up"), (0.8, "r")])
    traj = player.trajectory()
    restart = int(round(0.8 / config.env.control_dt_s))
    assert traj.pelvis_pos[restart - 1, 0] > 0.02 and abs(traj.pelvis_pos[restart, 0]) < 1e-9  # back at the start
    assert traj.cmd[restart, 0] == pytest.approx(0.6)  # the command in force is kept
    assert player.num_falls == 1 and not traj.fell[restart]  # the 800 N shove fells it once ...
    assert player.data.qpos[2] > 0.8  # ... and it stands again


def test_headless_replays_key_events(tmp_path):
    from hzd_mjx.evaluate.trajectory import read_csv

    scenario = tmp_path / "walk.json"
    scenario.write_text(json.dumps({"name": "walk", "duration_s": 4.0, "commands": [{"t": 0.0, "vx": 0.5, "vy": 0.0}]}))
    events = tmp_path / "events.json"
    events.write_text(json.dumps([{"t": 1.0, "key": "w"}, {"t": 1.5, "key": "kp8"}, {"t": 2.0, "key": "left"},
                                  {"t": 2.5, "key": "q"}, {"t": 2.5, "key": "q"}, {"t": 2.8, "key": "e"},
                                  {"t": 3.0, "key": "space"}]))
    out = tmp_path / "new" / "play.csv"
    assert cli.main(["--headless", "--scenario", str(scenario), "--events", str(events), "--csv", str(out)]) == 0
    rows = read_csv(out)
    t = rows["t"]
    np.testing.assert_allclose(rows["cmd_vx"], np.select([t < 1.0, t < 3.0], [0.5, 0.6], 0.0), atol=1e-6)
    np.testing.assert_allclose(rows["cmd_vy"], np.select([t < 2.0, t < 3.0], [0.0, 0.1], 0.0), atol=1e-6)
    np.testing.assert_allclose(rows["cmd_yaw_rate"], np.select([t < 2.5, t < 2.8, t < 3.0], [0.0, 0.2, 0.1], 0.0), atol=1e-6)
    assert rows["cmd_heading"][-1] == pytest.approx(0.2 * 0.3 + 0.1 * 0.2, abs=2e-3)  # the yaw rate's integral
    pushed = (t >= 1.5 - 1e-9) & (t <= 1.6 + 1e-9)  # 0.1 s on the kernel's float32 clock: to 1.6 s inclusive
    np.testing.assert_array_equal(rows["fx"], np.where(pushed, 40.0, 0.0))
    assert not rows["fy"].any() and not rows["fell"].any()
    assert rows["x"][-1] > 1.0  # it walked


def test_no_display_says_so(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(cli.sys, "platform", "linux")
    assert cli.main([]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no display" in err and "--headless" in err


@pytest.mark.parametrize("text, field", [
    ('[{"t": 1.0, "key": "x"}]', "[0].key"),
    ('[{"t": 1.0, "key": "w"}, {"t": "soon", "key": "w"}]', "[1].t"),
    ('[{"t": 1.0, "key": "w", "hold": 2}]', "[0].hold"),
    ('{"t": 1.0}', "JSON list"),
    ('[{"t": 1.0,', "not valid JSON"),
])
def test_bad_event_file(tmp_path, capsys, text, field):
    events = tmp_path / "events.json"
    events.write_text(text)
    assert cli.main(["--headless", "--scenario", "fixed_speed", "--events", str(events)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(events) in err and field in err


class _FakeViewer:
    """Stands in for `mujoco.viewer.launch_passive`'s handle: presses W at its first sync and, like MuJoCo's
    passive viewer, clears xfrc_applied at every sync and writes its mouse perturbation there."""

    def __init__(self, model, data, key_callback, num_syncs: int = 40):
        self.data, self.key_callback, self.syncs_left, self.texts = data, key_callback, num_syncs, []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def is_running(self) -> bool:
        return self.syncs_left > 0

    def sync(self) -> None:
        if self.syncs_left == 40:
            self.key_callback(ord("W"))
        self.syncs_left -= 1
        self.data.xfrc_applied[:] = 0.0
        self.data.xfrc_applied[1, 3] = 5.0  # a mouse torque on the pelvis

    def set_texts(self, texts) -> None:
        self.texts.append(texts)


def test_viewer_loop_takes_keys_and_keeps_the_mouse_perturbation(policy, monkeypatch):
    import mujoco.viewer

    from hzd_mjx.play import session

    theta, config = policy
    viewers = []
    monkeypatch.setattr(mujoco.viewer, "launch_passive",
                        lambda m, d, key_callback: viewers.append(_FakeViewer(m, d, key_callback)) or viewers[-1])
    player = session.Player(theta, config, Scenario("play", np.inf, (Command(0.0, 0.0, 0.0),)))
    assert cli.run_viewer(player) == 0
    assert player.command == (pytest.approx(0.1), 0.0, 0.0)
    assert player.data.xfrc_applied[1, 3] == 5.0  # the viewer's torque survived the kernel's push write
    labels, values = viewers[0].texts[-1][2:]
    assert "real-time factor" in labels and "+0.10" in values
    assert "command yaw rate" in labels and "+0.00 rad/s" in values
