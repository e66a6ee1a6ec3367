"""The largest survivable push, by bisection on the force magnitude, or by several probes a round.

Assumes survival is monotone in the force (survives(f) implies survives(f') for f' < f). A gait
need not be exactly monotone; the answer is then one survivable force on the boundary that the
bisection found, and `history` lists every probe so the report shows what was tried.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from hzd_mjx.evaluate.schema import PushSearchEntry


@dataclasses.dataclass(frozen=True)
class PushSearchResult:
    """status: 'found' (max_force_N survives, max_force_N + <= tol fails), 'low_fails' (even `low`
    fails: max_force_N is None), 'high_survives' (`high` survives: max_force_N = high is only a
    lower bound)."""

    max_force_N: float | None
    status: str
    bracket_N: tuple[float, float]  # largest known survivable (nan if none), smallest known fatal (inf if none)
    num_calls: int
    history: tuple[tuple[float, bool], ...]  # (force, survived) in call order

    def to_json(self) -> PushSearchEntry:
        """Forces to a micronewton (the probes' binary fractions otherwise print as 184.32000000000002)."""
        bracket = [round(value, 6) if math.isfinite(value) else None for value in self.bracket_N]
        force = None if self.max_force_N is None else round(self.max_force_N, 6)
        return {"max_force_N": force, "status": self.status, "bracket_N": bracket, "num_calls": self.num_calls,
                "history": [[round(f, 6), s] for f, s in self.history]}


def max_survivable_force(survives_fn: Callable[[float], bool], low: float, high: float, tol: float = 1.0) -> PushSearchResult:
    """Bisects [low, high] until the survivable/fatal bracket is at most `tol` wide.

    Calls survives_fn(low) first (if it fails: status 'low_fails'), then survives_fn(high) (if it
    survives: 'high_survives'), then about log2((high - low) / tol) more times.
    """
    if not 0 <= low < high:
        raise ValueError(f"push search: need 0 <= low < high, got low={low}, high={high}")
    if tol <= 0:
        raise ValueError(f"push search: tol must be > 0, got {tol}")
    history: list[tuple[float, bool]] = []

    def probe(force: float) -> bool:
        survived = bool(survives_fn(force))
        history.append((force, survived))
        return survived

    if not probe(low):
        return PushSearchResult(None, "low_fails", (float("nan"), low), 1, tuple(history))
    if probe(high):
        return PushSearchResult(high, "high_survives", (high, float("inf")), 2, tuple(history))
    while high - low > tol:
        middle = 0.5 * (low + high)
        if probe(middle):
            low = middle
        else:
            high = middle
    return PushSearchResult(low, "found", (low, high), len(history), tuple(history))


def max_survivable_forces(survives_fn: Callable[[list[tuple[int, float]]], Sequence[bool]],
                          brackets: Sequence[tuple[float, float, float]], probes_per_round: int = 4) -> list[PushSearchResult]:
    """Several searches at once, each with `probes_per_round` forces a round, all of a round in one call.

    brackets: (low, high, tol) per search. survives_fn([(search index, force), ...]) -> one bool each.
    The first round probes low, high and probes_per_round forces evenly inside; each later round probes
    probes_per_round forces evenly inside the bracket (largest survivable below the smallest fatal force,
    smallest fatal force), which shrinks it probes_per_round + 1 times, until it is at most tol wide. The
    statuses are `max_survivable_force`'s; with probes_per_round = 1 the probes are bisection's.
    """
    if probes_per_round < 1:
        raise ValueError(f"push search: probes_per_round must be >= 1, got {probes_per_round}")
    for low, high, tol in brackets:
        if not 0 <= low < high:
            raise ValueError(f"push search: need 0 <= low < high, got low={low}, high={high}")
        if tol <= 0:
            raise ValueError(f"push search: tol must be > 0, got {tol}")
    history: list[list[tuple[float, bool]]] = [[] for _ in brackets]
    results: list[PushSearchResult | None] = [None] * len(brackets)

    def inside(low: float, high: float) -> list[float]:
        return [low + (high - low) * (i + 1) / (probes_per_round + 1) for i in range(probes_per_round)]

    probes = [(i, force) for i, (low, high, _) in enumerate(brackets) for force in (low, high, *inside(low, high))]
    while probes:
        for (i, force), survived in zip(probes, survives_fn(probes), strict=True):
            history[i].append((force, bool(survived)))
        probes = []
        for i, (low, high, tol) in enumerate(brackets):
            if results[i] is not None:
                continue
            seen = dict(history[i])
            if not seen[low]:
                results[i] = PushSearchResult(None, "low_fails", (float("nan"), low), len(history[i]), tuple(history[i]))
                continue
            if seen[high]:
                results[i] = PushSearchResult(high, "high_survives", (high, float("inf")), len(history[i]),
                                              tuple(history[i]))
                continue
            fatal = min(force for force, survived in seen.items() if not survived)
            safe = max(force for force, survived in seen.items() if survived and force < fatal)
            if fatal - safe <= tol:
                results[i] = PushSearchResult(safe, "found", (safe, fatal), len(history[i]), tuple(history[i]))
            else:
                probes += [(i, force) for force in inside(safe, fatal)]
    return results
