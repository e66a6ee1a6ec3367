"""benchmarks/peers.py runs every peer at a tiny size and writes well-formed rows; ours and evosax's OpenAI-ES,
given the same seed, evaluate the same first population. No timing is asserted: speed lives in RESULTS.md."""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib

import pytest

# Every test here shares one module fixture that trains the peers' ES for minutes.
pytestmark = pytest.mark.slow

BENCHMARKS = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
GENERATIONS = 3
POPULATION = 4
EPISODE_STEPS = 50
EVOSAX_PEERS = ("evosax-openai-es-mjx", "evosax-openai-es-native")
HAS_EVOSAX = importlib.util.find_spec("evosax") is not None


def _load_peers():
    spec = importlib.util.spec_from_file_location("peers_benchmark", BENCHMARKS / "peers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


peers = _load_peers()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One run of every available peer (each compiled once): (rows returned, rows written to --json)."""
    chosen = [p for p in peers.PEERS if HAS_EVOSAX or p not in EVOSAX_PEERS]
    out = tmp_path_factory.mktemp("peers") / "peers.json"
    rows = peers.main(["--peers", *chosen, "--population", str(POPULATION), "--episode-steps", str(EPISODE_STEPS),
                       "--generations", str(GENERATIONS), "--seeds", "0", "--json", str(out)])
    return rows, json.loads(out.read_text())


def _row(rows: list[dict], peer: str) -> dict:
    if peer in EVOSAX_PEERS:
        pytest.importorskip("evosax", reason="evosax is not installed (pip install -e '.[peers]')")
    (row,) = [r for r in rows if r["peer"] == peer]
    return row


@pytest.mark.slow
def test_the_json_holds_the_rows_returned(run):
    rows, written = run
    assert written == rows
    assert [r["peer"] for r in rows] == [p for p in peers.PEERS if HAS_EVOSAX or p not in EVOSAX_PEERS]


@pytest.mark.parametrize("peer", peers.PEERS)
def test_each_row_is_well_formed_and_its_return_changed(run, peer):
    row = _row(run[0], peer)
    assert set(peers.ROW_KEYS) <= set(row)
    assert row["backend"] == peer.rsplit("-", 1)[1] and isinstance(row["device"], str) and row["device"]
    assert row["seed"] == 0 and row["population"] == POPULATION and row["episode_steps"] == EPISODE_STEPS
    assert row["generations"] == GENERATIONS
    for key in ("samples_per_s", "wall_s"):
        assert isinstance(row[key], float) and math.isfinite(row[key]) and row[key] > 0, (key, row[key])
    assert isinstance(row["compile_s"], float) and row["compile_s"] >= 0
    padded = row["padded_samples_per_s"]
    if row["backend"] == "mjx":  # MJX computes the steps of fallen robots too: at least the live ones
        assert isinstance(padded, float) and padded >= row["samples_per_s"] * (1 - 1e-9)
    else:
        assert padded is None
    samples = row["samples_per_generation"]
    assert len(samples) == GENERATIONS
    assert all(0 < s <= POPULATION * EPISODE_STEPS for s in samples)
    returns = row["return_per_generation"]
    assert len(returns) == GENERATIONS and all(isinstance(r, float) and math.isfinite(r) for r in returns)
    assert len(set(returns)) > 1, returns  # the peer's search moved (or its episodes changed)
    assert isinstance(row["notes"], str) and row["notes"]


@pytest.mark.parametrize("backend", ("mjx", "native"))
def test_ours_and_evosax_evaluate_the_same_first_population(run, backend):
    ours = _row(run[0], f"ours-{backend}")
    theirs = _row(run[0], f"evosax-openai-es-{backend}")
    assert theirs["samples_per_generation"][0] == ours["samples_per_generation"][0]
    assert theirs["return_per_generation"][0] == pytest.approx(ours["return_per_generation"][0], rel=1e-5)


def test_fewer_than_two_generations_are_refused():
    with pytest.raises(SystemExit):
        peers.parse_args(["--generations", "1"])
