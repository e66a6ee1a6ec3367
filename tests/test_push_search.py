"""Bisection for the largest survivable push, on threshold functions with known answers."""

import json
import math

import pytest

from hzd_mjx.evaluate.push_search import max_survivable_force


class Threshold:
    """Survives every force up to `limit` (inclusive); counts calls."""

    def __init__(self, limit):
        self.limit = limit
        self.calls = []

    def __call__(self, force):
        self.calls.append(force)
        return force <= self.limit


@pytest.mark.parametrize("limit, low, high, tol", [(37.3, 0.0, 300.0, 1.0), (45.0, 0.0, 300.0, 1.0),
                                                    (0.4, 0.0, 100.0, 1.0), (123.456, 10.0, 200.0, 0.1)])
def test_finds_the_threshold_within_tol(limit, low, high, tol):
    survives = Threshold(limit)
    result = max_survivable_force(survives, low, high, tol)
    assert result.status == "found"
    assert limit - tol < result.max_force_N <= limit
    survivable, fatal = result.bracket_N
    assert survivable == result.max_force_N and fatal > limit and fatal - survivable <= tol
    # low, high, then one halving per bisection step.
    expected_calls = 2 + math.ceil(math.log2((high - low) / tol))
    assert result.num_calls == len(survives.calls) == expected_calls
    assert [f for f, _ in result.history] == survives.calls
    assert all(survived == (f <= limit) for f, survived in result.history)


def test_low_fails():
    survives = Threshold(-1.0)
    result = max_survivable_force(survives, 0.0, 300.0)
    assert result.status == "low_fails" and result.max_force_N is None
    assert survives.calls == [0.0] and result.num_calls == 1
    json.dumps(result.to_json(), allow_nan=False)  # no NaN in the report


def test_high_survives():
    survives = Threshold(1e9)
    result = max_survivable_force(survives, 0.0, 300.0)
    assert result.status == "high_survives" and result.max_force_N == 300.0
    assert survives.calls == [0.0, 300.0]
    assert result.to_json()["bracket_N"] == [300.0, None]


def test_bad_arguments():
    with pytest.raises(ValueError, match="low < high"):
        max_survivable_force(Threshold(1), 10.0, 5.0)
    with pytest.raises(ValueError, match="low < high"):
        max_survivable_force(Threshold(1), -1.0, 5.0)
    with pytest.raises(ValueError, match="tol"):
        max_survivable_force(Threshold(1), 0.0, 5.0, tol=0.0)
