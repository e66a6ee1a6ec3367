"""Fuzzing the train CLI's config parsing and validation with hypothesis (issue 27).

Overrides on the smoke preset, with keys of the real config dataclasses (and a few wrong ones) and values
valid and not: numbers in every notation, nan and inf, strings, lists, broken YAML. Each command line is
either accepted, and the config holds what was asked and only finite numbers, or refused with a one-line
ConfigError or UsageError naming the key; any other exception fails the test. No training.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hzd_mjx import config as config_lib, train, usage
from hzd_mjx.config import Config, ConfigError

UNKNOWN = object()  # a value whose parse the test does not predict: only refused cleanly or accepted finite


def _leaf_fields(cls: type = Config, prefix: str = "") -> dict[str, typing.Any]:
    """Dotted key -> annotation of every leaf field of the config."""
    hints, leaves = typing.get_type_hints(cls), {}
    for field in dataclasses.fields(cls):
        key = f"{prefix}{field.name}"
        annotation = hints[field.name]
        leaves.update(_leaf_fields(annotation, f"{key}.") if dataclasses.is_dataclass(annotation) else {key: annotation})
    return leaves


FIELDS = _leaf_fields()
WRONG_KEYS = ["env", "es", "nope", "es.nope", "env.physics_dt", "nope.sigma", "es.sigma.x", "policy.hidden_sizes.y"]
CHOICES = ["feet", "full", "measured", "nominal", "mid_step", "step_means", "jax", "numba", "auto", "native", "mjx",
           "", "runs/walk"]
NON_FINITE = [".inf", "-.inf", ".nan", "inf", "-inf", "nan", "NaN", "+Infinity", "1e999", "-1e999", "1" + "0" * 400]
BROKEN = ["[0.1", "{a: 1", "a: b: c", "'open", '"open', "!!python/object/apply:os.getcwd []", "*x", "&x", "- -",
          "%YAML", "@x", "`x", "[1, [2", "null", "~", "[]", "{}", "{a: 1}", "[[1, 2], [3]]", "yes", "0x1F", "1_000",
          "1:30", "010", "9" * 5000]


def _float_of(text: str) -> float:
    return float(text.replace(".inf", "inf").replace(".nan", "nan"))


@st.composite
def float_texts(draw) -> tuple[str, float]:
    """(text, the float it means) in one of the usual notations, sometimes not finite."""
    if draw(st.integers(0, 7)) == 0:
        text = draw(st.sampled_from(NON_FINITE))
        return text, _float_of(text)
    x = draw(st.one_of(st.floats(-2.0, 2.0), st.floats(1e-6, 1e-2), st.floats(allow_nan=False, allow_infinity=False),
                       st.integers(-1000, 1000).map(float)))
    notation = draw(st.sampled_from(["repr", "e", "E", "g", "short", "plus", "integer"]))
    if notation == "e":
        text = f"{x:e}"
    elif notation == "E":
        text = f"{x:.3E}"
    elif notation == "g":
        text = f"{x:.3g}"
    elif notation == "short" and 0 < abs(x) < 1 and "e" not in repr(x):
        text = repr(x).replace("0.", ".", 1)  # .5, -.5
    elif notation == "plus" and not repr(x).startswith("-"):
        text = f"+{x!r}"
    elif notation == "integer" and x.is_integer() and abs(x) < 1e15:
        text = str(int(x))
    else:
        text = repr(x)
    return text, float(text)


def _list_text(items: list[tuple[str, typing.Any]]) -> tuple[str, tuple]:
    return "[" + ", ".join(text for text, _ in items) + "]", tuple(value for _, value in items)


def valid_typed(annotation: typing.Any) -> st.SearchStrategy[tuple[str, typing.Any]]:
    """(text, expected value) of the annotation's type (not necessarily in the field's range)."""
    if annotation is float:
        return float_texts()
    if annotation is int:
        return st.one_of(st.integers(-10, 10_000), st.integers()).map(lambda n: (str(n), n))
    if annotation is bool:
        return st.sampled_from([("true", True), ("false", False), ("True", True), ("FALSE", False)])
    if annotation is str:
        quoted = st.text(st.characters(max_codepoint=0xFFFF, exclude_categories=("Cs",)), max_size=12)
        return st.one_of(st.sampled_from(CHOICES).map(lambda s: (s, s)), quoted.map(lambda s: (json.dumps(s), s)))
    args = typing.get_args(annotation)
    if type(None) in args:  # `X | None`
        (other,) = [a for a in args if a is not type(None)]
        return st.one_of(st.sampled_from([("null", None), ("~", None)]), valid_typed(other))
    if len(args) == 2 and args[1] is Ellipsis:
        return st.lists(valid_typed(args[0]), max_size=9).map(_list_text)
    return st.tuples(*(valid_typed(a) for a in args)).map(lambda items: _list_text(list(items)))


@st.composite
def overrides(draw) -> tuple[str, str, typing.Any]:
    """(key, value text, expected value or UNKNOWN)."""
    if draw(st.integers(0, 9)) == 0:
        key = draw(st.sampled_from(WRONG_KEYS))
        return key, draw(st.one_of(st.sampled_from(BROKEN), float_texts().map(lambda t: t[0]))), UNKNOWN
    key = draw(st.sampled_from(sorted(FIELDS)))
    if draw(st.integers(0, 3)) == 0:
        return key, draw(st.one_of(st.sampled_from(BROKEN + NON_FINITE), st.text(max_size=16))), UNKNOWN
    text, value = draw(valid_typed(FIELDS[key]))
    return key, text, value


def _value(config: Config, key: str) -> typing.Any:
    for part in key.split("."):
        config = getattr(config, part)
    return config


def _numbers(value: typing.Any) -> list[float]:
    if isinstance(value, dict):
        return [n for v in value.values() for n in _numbers(v)]
    if isinstance(value, list):
        return [n for v in value for n in _numbers(v)]
    return [value] if isinstance(value, float) else []


def _names(message: str, key: str) -> bool:
    """Whether the message names the key, or one of its dotted prefixes (the part found wrong)."""
    parts = key.split(".")
    prefixes = [".".join(parts[:i]) for i in range(len(parts), 0, -1)]
    return any(re.search(rf"(?<![\w.]){re.escape(prefix)}(?![\w])", message) for prefix in prefixes)


def check_command_line(given_overrides: list[tuple[str, str, typing.Any]]) -> Config | None:
    """Runs the train CLI's parsing and validation; asserts the outcome; returns the config if accepted."""
    argv = ["--config", "smoke", "--run-dir", "runs/fuzz", *(f"{key}={text}" for key, text, _ in given_overrides)]
    try:
        config, _ = train.resolve_config(train.build_parser().parse_args(argv))
    except (ConfigError, usage.UsageError) as error:
        message = str(error)
        assert len(message.splitlines()) == 1, message
        assert any(_names(message, key) for key, _, _ in given_overrides), message
        return None
    expected = {}
    for i, (key, _, value) in enumerate(given_overrides):
        replaced_later = any(key == later or key.startswith(f"{later}.") for later, _, _ in given_overrides[i + 1:])
        if key in FIELDS and value is not UNKNOWN and not replaced_later:
            expected[key] = value
    for key, value in expected.items():
        assert _value(config, key) == value, (key, _value(config, key), value)
    assert all(math.isfinite(n) for n in _numbers(config_lib.to_dict(config)))
    return config


@settings(max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(overrides(), min_size=1, max_size=3))
def test_every_override_is_accepted_as_asked_or_refused_in_one_line(given_overrides):
    check_command_line(given_overrides)


def test_the_fuzzer_sees_both_outcomes():
    """The generators reach accepted and refused command lines alike (a fuzzer refusing everything proves little)."""
    assert check_command_line([("env.physics_dt_s", "5e-4", 5e-4), ("es.sigma", ".1", 0.1)]) is not None
    assert check_command_line([("env.physics_dt_s", "nan", math.nan)]) is None
    assert check_command_line([("es.sigma.x", "[0.1", UNKNOWN)]) is None


@pytest.mark.parametrize("given_overrides", [
    ["env.physics_dt_s=5e-4", "env.control_dt_s=1e-3", "env.episode_steps=200"],
    ["env.command_vx_range=[-5e-1, 1E0]", "env.max_abs_angle_rad=5E-1", "env.episode_steps=100"],
])
def test_configs_in_exponent_notation_roll_out_without_nan(given_overrides):
    """0.1 s on the native backend: what these notations parse to is a config that simulates."""
    from hzd_mjx.backends import make_backend

    config = config_lib.load_config("smoke", [*given_overrides, "es.population_size=2"])
    backend = make_backend(config, "native", num_envs=2)
    thetas = np.tile(np.asarray(backend.task.policy.init(jax.random.PRNGKey(0))), (2, 1))
    result = backend.evaluate(thetas, jax.random.split(jax.random.PRNGKey(1), 2))
    assert np.all(np.isfinite(np.asarray(result.total_return))) and not np.any(np.asarray(result.diverged))
    assert np.all(np.asarray(result.length_steps) > 0)
