"""One run directory holds one run: fresh starts, resumes and damaged records (`hzd_mjx.rundir`, `train.check_run_dir`).

Every refusal is one line on stderr, exit status 2, and leaves the directory exactly as it was.
"""

from __future__ import annotations

import pathlib
import shutil

import pytest

from hzd_mjx import checkpoint, rundir, train
from hzd_mjx.rundir import read_metrics

TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=1", "train.backend=native"]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> pathlib.Path:
    """A smoke run of one generation with one checkpoint: copy it before changing it."""
    run_dir = tmp_path_factory.mktemp("trained") / "run"
    assert train.main(["--no-progress", "--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=1"]) == 0
    return run_dir


def _copy(run_dir: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    return pathlib.Path(shutil.copytree(run_dir, tmp_path / "run"))


def _snapshot(run_dir: pathlib.Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}


def _finished_run(trained_run: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
    """A run as a finished or shipped one is kept: its records and best/, no numbered checkpoint."""
    run_dir = _copy(trained_run, tmp_path)
    (run_dir / "gen_000001").rename(run_dir / rundir.BEST_DIR)
    (run_dir / rundir.GATES_FILE).write_text('{"generation": 1, "passed": true, "num_pass": 12, "num_total": 12}\n')
    return run_dir


def _refused(capsys, run_dir: pathlib.Path, *args: str) -> str:
    before = _snapshot(run_dir)
    assert train.main(["--no-progress", "--run-dir", str(run_dir), *args]) == 2
    assert _snapshot(run_dir) == before, "a refused command changed the run directory"
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_a_fresh_start_refuses_a_directory_that_holds_a_run(trained_run, tmp_path, capsys):
    run_dir = _copy(trained_run, tmp_path)
    line = _refused(capsys, run_dir, "--config", "smoke", *TINY)
    assert line == (f"error: --run-dir {run_dir} already holds a run (config.yaml, metrics.jsonl, gen_000001/); "
                    "pass --resume to continue it, or choose another --run-dir")


def test_a_fresh_start_refuses_a_finished_run_with_only_best(trained_run, tmp_path, capsys):
    run_dir = _finished_run(trained_run, tmp_path)
    line = _refused(capsys, run_dir, "--config", "smoke", *TINY)
    assert line.startswith(f"error: --run-dir {run_dir} already holds a run (config.yaml, metrics.jsonl, gates.jsonl, best/)")


def test_a_fresh_start_takes_an_empty_directory(trained_run, tmp_path):
    run_dir = tmp_path / "empty"
    run_dir.mkdir()
    (run_dir / "notes.txt").write_text("mine")  # not a run's file: left alone
    assert train.main(["--no-progress", "--config", "smoke", "--run-dir", str(run_dir), *TINY, "train.num_generations=1"]) == 0
    assert (run_dir / "notes.txt").read_text() == "mine" and [r["generation"] for r in read_metrics(run_dir)] == [1]


def test_resume_refuses_a_run_with_only_best_and_records(trained_run, tmp_path, capsys):
    run_dir = _finished_run(trained_run, tmp_path)
    line = _refused(capsys, run_dir, "--resume")
    assert line == (f"error: --resume: {run_dir} holds no checkpoint to continue from, only a run's records "
                    "(gates.jsonl, best/), left as they are: start a new run in another --run-dir; "
                    f"train.init_params={run_dir / 'best'} starts one from its best policy")


def test_resume_refuses_a_run_whose_every_checkpoint_is_damaged(trained_run, tmp_path, capsys):
    run_dir = _copy(trained_run, tmp_path)
    for path in (run_dir / "gen_000001" / "params").rglob("*"):
        if path.is_file():
            path.write_bytes(b"\0" * 16)
    with pytest.warns(UserWarning, match="is damaged"):
        line = _refused(capsys, run_dir, "--resume")
    assert line == (f"error: checkpoint: every checkpoint in {run_dir} is damaged (gen_000001); nothing was changed: "
                    "restore one, or start a new run in another --run-dir")


def test_resume_removes_a_torn_last_metrics_line_and_says_so(trained_run, tmp_path, capsys):
    run_dir = _copy(trained_run, tmp_path)
    torn = '{"generation": 2, "mean_ret'  # killed in the middle of a write
    with open(run_dir / rundir.METRICS_FILE, "a") as file:
        file.write(torn)
    assert train.main(["--no-progress", "--run-dir", str(run_dir), "--resume", "train.num_generations=2"]) == 0
    assert (f"--resume: {run_dir / rundir.METRICS_FILE}: removed its torn last line ({len(torn)} bytes, an interrupted write)"
            in capsys.readouterr().out)
    assert [r["generation"] for r in read_metrics(run_dir)] == [1, 2]
    assert checkpoint.load_params(run_dir)[2]["generation"] == 2


@pytest.mark.parametrize("name", [rundir.METRICS_FILE, rundir.GATES_FILE])
def test_resume_refuses_damaged_records(trained_run, tmp_path, capsys, name):
    run_dir = _copy(trained_run, tmp_path)
    good = (run_dir / rundir.METRICS_FILE).read_text().splitlines()[0]
    (run_dir / name).write_text(f"{good}\nnot json\n{good}\n")
    line = _refused(capsys, run_dir, "--resume")
    assert line == (f"error: {run_dir / name}: line 2 is not a record with a 'generation' (the file is damaged; "
                    "restore it, or start a new run in another --run-dir)")


@pytest.mark.parametrize("keep", [0, 0.5, -3])
def test_resume_refuses_an_emptied_or_truncated_config(trained_run, tmp_path, capsys, keep):
    """Cut to nothing, to half its lines, or by its last three lines (its end marker and its last keys)."""
    run_dir = _copy(trained_run, tmp_path)
    path = run_dir / rundir.CONFIG_FILE
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:keep] if keep < 0 else lines[: int(len(lines) * keep)]))
    line = _refused(capsys, run_dir, "--resume")
    assert line.startswith(f"error: config: {path}: incomplete, without ")
    assert line.endswith("(a damaged or foreign file; restore it, or start a new run in another --run-dir)")


def test_resume_of_a_run_that_died_before_its_first_checkpoint_starts_it_again(trained_run, tmp_path, capsys):
    run_dir = _copy(trained_run, tmp_path)
    shutil.rmtree(run_dir / "gen_000001")  # as if killed while writing it (orbax leaves a temporary, no checkpoint)
    (run_dir / "gen_000001.orbax-checkpoint-tmp-1").mkdir()
    unsaved = (run_dir / rundir.METRICS_FILE).read_text()
    assert train.main(["--no-progress", "--run-dir", str(run_dir), "--resume", "train.num_generations=1"]) == 0
    out = capsys.readouterr().out
    assert f"--resume: no generation of {run_dir} was saved yet: starting at generation 0 ({run_dir / 'metrics.jsonl'}: " in out
    (aside,) = run_dir.glob("metrics.jsonl.unsaved-*")
    assert aside.read_text() == unsaved and [r["generation"] for r in read_metrics(run_dir)] == [1]
