"""Faults while training: SIGKILL at random moments (also mid-checkpoint), a full disk (injected during a checkpoint
write, and a real one where a small tmpfs can be mounted).

Nothing is lost: every resume starts from the newest complete checkpoint, at most train.checkpoint_every
generations are redone, a half-written checkpoint (orbax's `gen_NNNNNN.orbax-checkpoint-tmp`) is never loaded
and is removed when that generation is saved again, and the run ends with the parameters of an uninterrupted one.
"""

from __future__ import annotations

import pytest

import errno
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time

from hzd_mjx import checkpoint
from hzd_mjx.checkpoint import CheckpointManager
from hzd_mjx.train import main

CHECKPOINT_EVERY = 2
NUM_GENERATIONS = 30
TINY = ["env.episode_steps=200", "es.population_size=4", f"train.checkpoint_every={CHECKPOINT_EVERY}",
        "train.keep_checkpoints=2", "train.backend=native", f"train.num_generations={NUM_GENERATIONS}"]
# Each kill is one process start (~10 s here with JAX's persistent compilation cache, ~16 s without).
NUM_KILLS = 10
TEMPORARY = ".orbax-checkpoint-tmp"


def _start(run_dir, log_path, env, resume: bool) -> subprocess.Popen:
    command = [sys.executable, "-m", "hzd_mjx.train", "--no-progress", "--config", "smoke", "--run-dir", str(run_dir),
               *TINY, *(["--resume"] if resume else [])]
    with open(log_path, "w") as log:
        return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)


def _temporaries(run_dir) -> list[str]:
    return sorted(name for name in os.listdir(run_dir) if TEMPORARY in name) if run_dir.is_dir() else []


def _newest_complete(run_dir) -> int:
    generations = CheckpointManager(run_dir).generations()
    return generations[-1] if generations else 0


def _reached(run_dir) -> int:
    """The newest generation trained (metrics.jsonl is written before that generation's checkpoint)."""
    path = run_dir / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.exists() else []
    return max((json.loads(line)["generation"] for line in lines), default=0)  # a torn line fails here


def _kill_when(process: subprocess.Popen, mode: str, run_dir, rng: random.Random, deadline: float) -> None:
    """SIGKILLs `process`: 'early' after a random 0.2-4 s (while it imports and builds); 'mid-write' as soon as a
    checkpoint's temporary directory appears (orbax writes it, then renames it); 'after' a random 0-0.3 s after
    its first new complete checkpoint."""
    start_newest = _newest_complete(run_dir)
    if mode == "early":
        time.sleep(rng.uniform(0.2, 4.0))
    while mode != "early" and process.poll() is None and time.time() < deadline:
        if mode == "mid-write" and _temporaries(run_dir):
            break
        if mode == "after" and _newest_complete(run_dir) > start_newest:
            time.sleep(rng.uniform(0.0, 0.3))
            break
        time.sleep(0.001)
    process.send_signal(signal.SIGKILL)
    process.wait()


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    straight = tmp_path / "straight"  # uninterrupted; also fills the compilation cache the killed runs use
    assert _start(straight, tmp_path / "straight.log", env, resume=False).wait(timeout=300) == 0

    rng = random.Random(27)
    # A kill before anything is written, one in the run's first checkpoint write, then a seeded mix.
    modes = ["early", "mid-write"] + rng.sample(["early", "mid-write", "mid-write", "after", "after", "after", "after", "after"], 8)
    modes = modes[:NUM_KILLS]
    run_dir = tmp_path / "killed"
    deadline = time.time() + 600
    torn = 0
    for index, mode in enumerate(modes):
        newest = _newest_complete(run_dir)
        log_path = tmp_path / f"killed_{index}.log"
        process = _start(run_dir, log_path, env, resume=index > 0)
        _kill_when(process, mode, run_dir, rng, deadline)
        assert process.returncode == -signal.SIGKILL, (mode, log_path.read_text()[-2000:])
        log = log_path.read_text()
        # The process started from the newest complete checkpoint there was (none: generation 0).
        started = re.search(r"resumed from generation (\d+)|(starting at generation 0)", log)
        if started:
            assert int(started.group(1) or 0) == newest, (index, mode, log[-2000:])
        if mode == "mid-write":
            torn += bool(_temporaries(run_dir))
        # At most train.checkpoint_every generations trained and not saved.
        assert _reached(run_dir) - _newest_complete(run_dir) <= CHECKPOINT_EVERY, (index, mode)
    assert torn >= 2, "no kill landed inside a checkpoint write"  # the first checkpoint's write, at least

    newest = _newest_complete(run_dir)
    completed = _start(run_dir, tmp_path / "final.log", env, resume=True).wait(timeout=300)
    log = (tmp_path / "final.log").read_text()
    assert completed == 0, log[-2000:]
    assert f"resumed from generation {newest}" in log or newest == 0
    assert "damaged" not in log
    assert _temporaries(run_dir) == []  # each half-written checkpoint was removed when its generation was saved again
    assert CheckpointManager(run_dir).generations() == [NUM_GENERATIONS - CHECKPOINT_EVERY, NUM_GENERATIONS]
    mean, _, metadata = checkpoint.load_params(run_dir)
    reference, _, _ = checkpoint.load_params(straight)
    assert metadata["generation"] == NUM_GENERATIONS
    assert checkpoint.params_sha256(mean) == checkpoint.params_sha256(reference)  # bit for bit


@pytest.mark.slow
def test_full_disk_during_a_checkpoint_write(tmp_path, monkeypatch, capfd):
    """ENOSPC injected where orbax commits the written temporary directory: one line on fd 2 and nothing else (no
    traceback logged by orbax's threads), exit 1, the previous checkpoint intact and used by --resume."""
    from orbax.checkpoint._src.path import atomicity

    finalize = atomicity.AtomicRenameTemporaryPath.finalize

    async def full_disk_at_generation_4(self):
        if self.get_final().name == "gen_000004":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return await finalize(self)

    monkeypatch.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", full_disk_at_generation_4)
    run_dir = tmp_path / "run"
    command = ["--no-progress", "--config", "smoke", "--run-dir", str(run_dir), *TINY[:-1], "train.num_generations=6"]
    assert main(command) == 1
    lines = capfd.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"error: training failed: checkpoint: {run_dir / 'gen_000004'}: cannot be written"), lines
    assert "No space left on device" in lines[0]
    assert CheckpointManager(run_dir).generations() == [2]
    assert checkpoint.load_params(run_dir)[2]["generation"] == 2  # intact: its hashes verify

    monkeypatch.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", finalize)  # space freed
    assert main([*command, "--resume"]) == 0
    out = capfd.readouterr().out
    assert "resumed from generation 2" in out
    assert checkpoint.load_params(run_dir)[2]["generation"] == 6
    assert _temporaries(run_dir) == []


def _mount_tmpfs(path, size_kb: int, remount: bool = False) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    options = f"{'remount,' if remount else ''}size={size_kb}k"
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True).returncode == 0


@pytest.mark.slow
def test_a_really_full_disk_stops_the_run_with_one_line(tmp_path):
    """A run directory on a 600 KB tmpfs fills up: exit 1 and one line on stderr (whichever write fails: a checkpoint,
    metrics.jsonl or TensorBoard's events), the newest complete checkpoint intact; with more space --resume ends
    the run. Needs root (mount); skipped elsewhere."""
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _mount_tmpfs(disk, 600):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        run_dir = disk / "run"
        command = [sys.executable, "-m", "hzd_mjx.train", "--no-progress", "--config", "smoke", "--run-dir", str(run_dir),
                   *TINY[:-1], "train.num_generations=300"]
        env = dict(os.environ, JAX_PLATFORMS="cpu")
        full = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
        assert full.returncode == 1, full.stderr[-3000:]
        lines = full.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: training failed: "), full.stderr[-3000:]
        assert "No space left on device" in lines[0]
        newest = CheckpointManager(run_dir).generations()[-1]
        assert checkpoint.load_params(run_dir)[2]["generation"] == newest  # intact: its hashes verify

        assert _mount_tmpfs(disk, 8192, remount=True)  # space freed
        resumed = subprocess.run([*command[:-1], f"train.num_generations={newest + 4}", "--resume"], capture_output=True,
                                 text=True, env=env, timeout=600)
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        assert f"resumed from generation {newest}" in resumed.stdout
        assert checkpoint.load_params(run_dir)[2]["generation"] == newest + 4
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


# TensorBoard's events file on a full disk: its flush fails (writes only fill the file's buffer).
_TENSORBOARD_DISK_FULL = """import errno, os, sys
from tensorboardX import record_writer
def full(self):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
record_writer.RecordWriter.flush = full
from hzd_mjx.train import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_full_disk_under_tensorboard_stops_the_run_with_one_line(tmp_path):
    """TensorBoard's events cannot be written: the run stops at the first generation with one line and exit 1, not
    a traceback from TensorBoard's writer thread and a run blocked on its queue."""
    run_dir = tmp_path / "run"
    command = [sys.executable, "-c", _TENSORBOARD_DISK_FULL, "--no-progress", "--config", "smoke", "--run-dir", str(run_dir),
               *TINY[:-1], "train.num_generations=6"]
    result = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=300)
    assert result.returncode == 1, result.stderr[-3000:]
    assert result.stderr.strip().splitlines() == ["error: training failed: [Errno 28] No space left on device"], result.stderr[-3000:]
