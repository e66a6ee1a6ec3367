"""The search for the largest survivable push (bisection, and several probes a round), on threshold
functions with known answers."""

import json
import math

import pytest

from hzd_mjx.evaluate.push_search import max_survivable_force, max_survivable_forces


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


# ---------------------------------------------------------------------------------------------
# Several searches at once, several probes a round.


class Rounds:
    """survives_fn of `max_survivable_forces` over per-search limits; records each round's probes."""

    def __init__(self, limits):
        self.limits = limits
        self.rounds = []

    def __call__(self, probes):
        self.rounds.append(list(probes))
        return [force <= self.limits[i] for i, force in probes]


@pytest.mark.parametrize("probes", [1, 2, 4, 8])
def test_batched_searches_find_every_threshold_within_tol(probes):
    limits = [37.3, 45.0, 0.4, 123.456, 250.0]
    brackets = [(0.0, 300.0, 1.0), (0.0, 300.0, 1.0), (0.0, 100.0, 1.0), (10.0, 200.0, 0.1), (0.0, 300.0, 1.0)]
    survives = Rounds(limits)
    results = max_survivable_forces(survives, brackets, probes)
    for result, limit, (low, high, tol) in zip(results, limits, brackets):
        assert result.status == "found"
        assert limit - tol < result.max_force_N <= limit
        survivable, fatal = result.bracket_N
        assert survivable <= limit < fatal and fatal - survivable <= tol
        assert [f for f, _ in result.history][:2] == [low, high]
    # Each round shrinks every bracket probes + 1 times: ceil(log(300 / 1) / log(probes + 1)) rounds at most.
    assert len(survives.rounds) <= math.ceil(math.log(300.0 / 0.1) / math.log(probes + 1)) + 1
    assert all(len({i for i, _ in r}) > 1 for r in survives.rounds[:1])  # a round holds several searches


def test_more_probes_a_round_need_fewer_rounds_and_one_probe_is_bisection():
    counts = {}
    for probes in (1, 4, 8):
        survives = Rounds([184.3])
        result = max_survivable_forces(survives, [(0.0, 300.0, 1.0)], probes)[0]
        counts[probes] = len(survives.rounds)
        if probes == 1:
            bisection = max_survivable_force(Threshold(184.3), 0.0, 300.0, 1.0)
            assert [f for f, _ in result.history] == [f for f, _ in bisection.history]
            assert result.max_force_N == bisection.max_force_N
    assert counts[1] == 9 and counts[4] == 4 and counts[8] == 3


def test_batched_search_statuses_and_errors():
    low_fails, high_survives = max_survivable_forces(Rounds([-1.0, 1e9]), [(0.0, 50.0, 1.0), (0.0, 50.0, 1.0)], 3)
    assert low_fails.status == "low_fails" and low_fails.max_force_N is None
    assert high_survives.status == "high_survives" and high_survives.max_force_N == 50.0
    # Survival need not be monotone: the answer is the largest survivable force below the smallest fatal one.
    island = max_survivable_forces(lambda probes: [not 15.0 < f < 45.0 and f <= 100.0 for _, f in probes],
                                   [(0.0, 300.0, 1.0)], 9)[0]
    assert island.status == "found" and 14.0 < island.max_force_N <= 15.0 < island.bracket_N[1] <= 16.0
    with pytest.raises(ValueError, match="probes_per_round"):
        max_survivable_forces(Rounds([1.0]), [(0.0, 10.0, 1.0)], 0)
    with pytest.raises(ValueError, match="low < high"):
        max_survivable_forces(Rounds([1.0]), [(5.0, 1.0, 1.0)])
    with pytest.raises(ValueError, match="tol"):
        max_survivable_forces(Rounds([1.0]), [(0.0, 10.0, 0.0)])
