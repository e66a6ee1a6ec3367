"""Fuzzing evaluation's inputs with hypothesis (issue 27): scenario files and the CLI's numbers.

Scenario objects, valid and not (missing and unknown fields, wrong types, nan and inf, times out of order or
out of range, odd timesteps), go through the same parsing as `--scenario FILE`: each is accepted, or refused
with a one-line ScenarioError naming the file and the field; any other exception fails the test. The accepted
ones, cut to 0.1 s, then run as batches on the numba kernel (one per timestep) and must stay finite. The CLI's
numeric flags get numbers in every notation and words: accepted with finite, in-range values, or refused with
a one-line UsageError naming the flag.
"""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hzd_mjx import config as config_lib
from hzd_mjx.evaluate import cli, runner, scenarios, suite
from hzd_mjx.hzd.policy import make_policy
from hzd_mjx.usage import UsageError

FIELDS = ("name", "duration_s", "commands", "pushes", "dt", "track_last_s")
ROLLOUT_S = 0.1
ACCEPTED: list[scenarios.Scenario] = []  # filled by the scenario fuzz test, run by the rollout test after it

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-10, 100),
                    st.sampled_from([0.0, 0.0005, 0.00025, 0.001, 0.002, 0.0003, 0.1, 1.0, 2.0, 20.0, -1.0]))
junk = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.lists(st.integers(), max_size=3),
                 st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))
values = st.one_of(numbers, numbers, junk)
speeds = st.floats(-1.5, 1.5)


@st.composite
def valid_scenarios(draw) -> dict:
    """A well-formed scenario object (the format of `scenarios.parse_scenario`)."""
    duration = draw(st.sampled_from([0.05, 0.1, 0.5, 2.0, 20.0]))
    starts = sorted(draw(st.sets(st.floats(0.001, duration * 0.99), max_size=2)))
    data = {"name": draw(st.sampled_from(["fuzz", "a.b-c_1+", "X9"])), "duration_s": duration,
            "commands": [{"t": t, "vx": draw(speeds), "vy": draw(speeds)} for t in [0.0, *starts]]}
    if draw(st.booleans()):
        data["pushes"] = [{"t": draw(st.floats(0.0, duration * 0.99)), "duration_s": draw(st.floats(0.001, 1.0)),
                           "force_N": [draw(st.floats(-300, 300)) for _ in range(3)]}
                          for _ in range(draw(st.integers(0, 2)))]
    if draw(st.booleans()):
        data["dt"] = draw(st.sampled_from([0.0005, 0.00025, 0.001]))
    if draw(st.booleans()):
        data["track_last_s"] = draw(st.floats(0.01, duration))
    return data


@st.composite
def scenario_objects(draw) -> dict:
    """A valid scenario object, half of the time with one thing broken: a field set to any value, a field
    removed, an unknown field, or one entry of a command or push changed."""
    data = draw(valid_scenarios())
    change = draw(st.sampled_from(["none", "none", "set", "remove", "unknown", "entry"]))
    if change == "set":
        data[draw(st.sampled_from(FIELDS))] = draw(values)
    elif change == "remove":
        data.pop(draw(st.sampled_from(sorted(data))))
    elif change == "unknown":
        data[draw(st.sampled_from(["surprise", "Name", "duration"]))] = draw(values)
    elif change == "entry":
        entries = data.get("pushes") or data["commands"]
        entry = entries[draw(st.integers(0, len(entries) - 1))]
        entry[draw(st.sampled_from(sorted(entry) + ["extra"]))] = draw(values)
    return data


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario_objects())
def test_scenario_files_are_accepted_or_refused_in_one_line(data):
    text = json.dumps(data)  # what a file holds (nan/inf as JSON's NaN/Infinity, as json.load reads them)
    try:
        scenario = scenarios.parse_scenario(json.loads(text), "fuzz.json")
    except scenarios.ScenarioError as error:
        message = str(error)
        assert "\n" not in message and message.startswith("scenario fuzz.json: "), message
        root = message.removeprefix("scenario fuzz.json: ").split(":")[0].split(".")[0].split("[")[0]
        assert root in FIELDS or root in data, message  # the field named is a field of the format, or of the file
        return
    numbers_in = [scenario.duration_s, *(x for c in scenario.commands for x in (c.t, c.vx, c.vy)),
                  *(x for p in scenario.pushes for x in (p.t, p.duration_s, *p.force_N))]
    assert all(math.isfinite(x) for x in numbers_in)
    assert scenario.duration_s > 0 and scenario.commands[0].t == 0.0
    if scenario.dt is not None:
        assert 0 < scenario.dt <= scenarios.PAPER_CONTROL_DT_S
    if len(ACCEPTED) < 24:
        ACCEPTED.append(scenario)


@pytest.mark.slow
def test_accepted_scenarios_run_without_nan():
    """The accepted scenarios of the fuzz test above (and two of our own), cut to 0.1 s: one numba batch per
    physics step, an untrained policy; every sample finite."""
    config = config_lib.load_config("smoke")
    theta = np.asarray(make_policy(config.policy).init(jax.random.PRNGKey(0)))
    chosen = ACCEPTED + [scenarios.builtin_scenarios()["fixed_speed"],
                         scenarios.parse_scenario({"name": "fine", "duration_s": 1.0, "dt": 0.00025,
                                                   "commands": [{"t": 0.0, "vx": 0.3, "vy": 0.0}]})]
    short = [dataclasses.replace(s, duration_s=min(s.duration_s, ROLLOUT_S),
                                 commands=tuple(c for c in s.commands if c.t < ROLLOUT_S),
                                 pushes=tuple(p for p in s.pushes if p.t < ROLLOUT_S), track_last_s=None)
             for s in chosen]
    by_dt: dict = {}
    for scenario in short:
        by_dt.setdefault(scenario.dt or scenarios.PAPER_PHYSICS_DT_S, []).append(scenario)
    assert len(by_dt) >= 2
    for dt, group in by_dt.items():
        for traj in runner.simulate_batch(group, theta, suite.eval_config(config, dt)):
            assert len(traj) >= 1
            for field in ("pelvis_pos", "pelvis_vel", "rpy", "joint_q", "force", "cmd"):
                assert np.all(np.isfinite(getattr(traj, field))), field


FLAGS = {"--csv-hz": float, "--push-max-N": float, "--push-tol-N": float, "--floquet-eps": float,
         "--floquet-refine": int, "--jobs": int, "--push-probes": int}
texts = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-5, 1000).map(str),
                  st.sampled_from(["nan", "inf", "-inf", "1e-3", "5E2", ".5", "1_000", "", "two", "0x10", "1e400"]))


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(FLAGS)), texts, min_size=1, max_size=4))
def test_cli_numbers_are_accepted_or_refused_in_one_line(flags):
    argv = [item for flag, text in flags.items() for item in (flag, text)]
    try:
        args = cli.build_parser().parse_args(argv)
        cli.check_args(args)
    except UsageError as error:
        message = str(error)
        assert "\n" not in message and any(flag in message for flag in flags), message
        return
    assert all(math.isfinite(float(v)) for v in (args.csv_hz, args.push_max_N, args.push_tol_N, args.floquet_eps))
    assert args.csv_hz >= 100 and 0 < args.push_tol_N < args.push_max_N and args.floquet_eps > 0
    assert args.push_probes >= 1 and (args.jobs is None or args.jobs >= 1)


@pytest.mark.parametrize("argv, flag", [(["--csv-hz", "nan"], "--csv-hz"), (["--push-max-N", "inf"], "--push-max-N"),
                                        (["--jobs", "1.5"], "--jobs"), (["--push-tol-N", "-1"], "--push-tol-N")])
def test_the_number_fuzz_sees_refusals(argv, flag):
    """The property above is not vacuous: these are refused, naming their flag."""
    with pytest.raises(UsageError, match=flag):
        cli.check_args(cli.build_parser().parse_args(argv))
