"""Scenario files: the built-in suite, the JSON format and its errors, schedules at control ticks."""

import json

import pytest

from hzd_mjx.evaluate import scenarios
from hzd_mjx.evaluate.scenarios import ScenarioError, load_scenario, parse_scenario


def _valid() -> dict:
    return {
        "name": "my_test",
        "duration_s": 10.0,
        "commands": [{"t": 0.0, "vx": 0.5, "vy": 0.0}, {"t": 4.0, "vx": 1.0, "vy": -0.1}],
        "pushes": [{"t": 2.0, "duration_s": 0.1, "force_N": [25.0, 0.0, 0.0]}],
    }


def test_builtin_suite_holds_the_papers_tests():
    suite = scenarios.builtin_scenarios()
    fixed = suite["fixed_speed"]
    assert fixed.duration_s == 20.0 and [(c.vx, c.vy) for c in fixed.commands] == [(0.5, 0.0)]
    assert fixed.tracking_window_s == 15.0
    varying = suite["varying_speed"]
    assert varying.duration_s == 30.0
    vx = [c.vx for c in varying.commands]
    vy = [c.vy for c in varying.commands]
    assert min(vx) == -0.5 and max(vx) == 1.0 and min(vy) == -0.3 and max(vy) == 0.3
    for name, (vx, vy) in {"speed_vx_-0.5": (-0.5, 0), "speed_vx_+0.0": (0, 0), "speed_vx_+0.5": (0.5, 0),
                           "speed_vx_+1.0": (1.0, 0), "speed_vy_-0.3": (0, -0.3), "speed_vy_+0.3": (0, 0.3)}.items():
        s = suite[name]
        assert s.duration_s == 15.0 and s.tracking_window_s == 10.0
        assert (s.commands[0].vx, s.commands[0].vy) == (vx, vy) and not s.pushes
    expected_pushes = {"push_forward_25N_vx_+0.0": (0.0, 25), "push_forward_25N_vx_+0.5": (0.5, 25),
                       "push_backward_25N_vx_+0.0": (0.0, -25), "push_backward_25N_vx_+0.8": (0.8, -25),
                       "push_forward_40N_vx_+0.0": (0.0, 40), "push_forward_40N_vx_+0.5": (0.5, 40),
                       "push_backward_45N_vx_+0.0": (0.0, -45), "push_backward_45N_vx_+0.5": (0.5, -45)}
    for name, (vx, fx) in expected_pushes.items():
        s = suite[name]
        assert s.duration_s == 10.0 and s.commands[0].vx == vx
        assert s.pushes == (scenarios.Push(2.0, 0.1, (float(fx), 0.0, 0.0)),)
    assert all(scenarios._NAME_RE.match(name) for name in suite)


def test_the_extended_commands_are_a_group_of_their_own():
    """Turning in place, circles and speeds beyond the trained range: loadable by name, in neither the paper's
    suite (the default run) nor the gates' targets."""
    from hzd_mjx import gates

    extended = scenarios.extended_scenarios()
    expected = {"turn_in_place_+0.5": (0.0, 0.0, 0.5), "turn_in_place_-0.5": (0.0, 0.0, -0.5),
                "circle_vx_+0.5_yaw_+0.3": (0.5, 0.0, 0.3), "circle_vx_+0.5_yaw_-0.3": (0.5, 0.0, -0.3),
                "speed_vx_+1.5": (1.5, 0.0, 0.0), "speed_vx_-1.0": (-1.0, 0.0, 0.0),
                "speed_vy_+0.5": (0.0, 0.5, 0.0), "speed_vy_-0.5": (0.0, -0.5, 0.0)}
    assert {name: (s.commands[0].vx, s.commands[0].vy, s.commands[0].yaw_rate) for name, s in extended.items()} == expected
    assert all(s.duration_s == 15.0 and not s.pushes and len(s.commands) == 1 for s in extended.values())
    assert not set(extended) & set(scenarios.builtin_scenarios()) and not set(extended) & set(gates.PAPER_SUITE)
    assert load_scenario("turn_in_place_-0.5") == extended["turn_in_place_-0.5"]
    assert all(scenarios._NAME_RE.match(name) for name in extended)
    assert all(c.yaw_rate == 0.0 for s in scenarios.builtin_scenarios().values() for c in s.commands)


def test_push_search_scenario_directions():
    for direction, unit in (("forward", (1, 0)), ("backward", (-1, 0)), ("left", (0, 1)), ("right", (0, -1))):
        s = scenarios.push_search_scenario(direction, 30.0)
        assert s.commands[0].vx == 0.5 and s.duration_s == 10.0
        assert s.pushes[0].force_N == (30.0 * unit[0], 30.0 * unit[1], 0.0)
        assert s.pushes[0].t == 2.0 and s.pushes[0].duration_s == 0.1


def test_load_by_name_and_file_round_trip(tmp_path):
    assert load_scenario("fixed_speed") == scenarios.builtin_scenarios()["fixed_speed"]
    data = dict(_valid(), dt=0.00025, track_last_s=4.0)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    loaded = load_scenario(path)
    assert loaded.name == "my_test" and loaded.dt == 0.00025 and loaded.tracking_window_s == 4.0
    assert loaded.commands[1] == scenarios.Command(4.0, 1.0, -0.1) and loaded.commands[1].yaw_rate == 0.0
    assert parse_scenario(loaded.to_dict()) == loaded
    assert "yaw_rate" not in loaded.to_dict()["commands"][0]  # the file format of a scenario without turning
    turning = _valid()
    turning["commands"][1]["yaw_rate"] = -0.3
    parsed = parse_scenario(turning)
    assert parsed.commands[1] == scenarios.Command(4.0, 1.0, -0.1, -0.3)
    assert parse_scenario(parsed.to_dict()) == parsed
    no_pushes = _valid()
    del no_pushes["pushes"]
    assert parse_scenario(no_pushes).pushes == ()


def _without(key):
    data = _valid()
    del data[key]
    return data


def _with(**changes):
    data = _valid()
    data.update(changes)
    return data


def _command(index, **changes):
    data = _valid()
    data["commands"][index].update(changes)
    return data


def _push(**changes):
    data = _valid()
    data["pushes"][0].update(changes)
    return data


BAD = {
    "missing name": (_without("name"), "name: missing field"),
    "missing duration": (_without("duration_s"), "duration_s: missing field"),
    "missing commands": (_without("commands"), "commands: missing field"),
    "duration as string": (_with(duration_s="20"), "duration_s: expected a number"),
    "duration as bool": (_with(duration_s=True), "duration_s: expected a number"),
    "negative duration": (_with(duration_s=-1.0), "duration_s: must be > 0"),
    "zero duration": (_with(duration_s=0), "duration_s: must be > 0"),
    "unknown field": (_with(speed=3), "speed: unknown field"),
    "name not a string": (_with(name=3), "name: expected a non-empty string"),
    "name with a slash": (_with(name="a/b"), "name: expected a non-empty string"),
    "commands not a list": (_with(commands={"t": 0}), "commands: expected a list"),
    "empty commands": (_with(commands=[]), "commands: must hold at least one command"),
    "command not an object": (_with(commands=[3]), "commands[0]: expected an object"),
    "command missing vy": (_with(commands=[{"t": 0, "vx": 0.1}]), "commands[0].vy: missing field"),
    "command unknown field": (_command(0, yaw=1.0), "commands[0].yaw: unknown field"),
    "command vx string": (_command(1, vx="fast"), "commands[1].vx: expected a number"),
    "command yaw rate string": (_command(1, yaw_rate="left"), "commands[1].yaw_rate: expected a number"),
    "command yaw rate bool": (_command(0, yaw_rate=True), "commands[0].yaw_rate: expected a number"),
    "first command late": (_command(0, t=1.0), "commands[0].t: the first command must start at t = 0"),
    "non-increasing times": (_command(1, t=0.0), "commands[1].t: command times must increase strictly"),
    "command after the end": (_command(1, t=10.0), "commands[1].t: must be < duration_s"),
    "pushes not a list": (_with(pushes={}), "pushes: expected a list"),
    "push negative duration": (_push(duration_s=-0.1), "pushes[0].duration_s: must be > 0"),
    "push missing force": (_with(pushes=[{"t": 2.0, "duration_s": 0.1}]), "pushes[0].force_N: missing field"),
    "push force of two": (_push(force_N=[1.0, 2.0]), "pushes[0].force_N: expected a list of 3 numbers"),
    "push force not numbers": (_push(force_N=[1.0, "x", 0]), "pushes[0].force_N[1]: expected a number"),
    "push before start": (_push(t=-1.0), "pushes[0].t: must be in [0, duration_s"),
    "push after end": (_push(t=11.0), "pushes[0].t: must be in [0, duration_s"),
    "push unknown field": (_push(body="pelvis"), "pushes[0].body: unknown field"),
    "dt negative": (_with(dt=-0.001), "dt: must be > 0"),
    "dt not dividing": (_with(dt=0.0003), "dt: must be > 0 and divide"),
    "track window too long": (_with(track_last_s=11.0), "track_last_s: must be in (0, duration_s"),
    "not an object": ([1, 2], ": expected an object"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_malformed_files_fail_with_one_line_naming_the_field(tmp_path, case):
    data, expected = BAD[case]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"scenario {path}: ")
    assert expected in message, message


def test_unreadable_inputs(tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"name": "x", ')
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_scenario(broken)
    with pytest.raises(ScenarioError, match="no such file, and not a built-in scenario"):
        load_scenario(tmp_path / "absent.json")
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario("fixed_sped")
