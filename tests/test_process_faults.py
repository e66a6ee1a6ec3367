"""Faults of a multi-process run (2 local processes, gloo): a killed process, a resume with another process count.

Killing one process (the coordinator, process 0, or the other) makes the survivor stop within 60 s with one
line on stderr naming the lost process, not a hang in a collective or the runtime's multi-line abort; the same
commands plus --resume then end with the parameters of an uninterrupted run, bit for bit. The stderr filter
that turns the runtime's abort report into that line is tested on its own, on a report the runtime wrote.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from hzd_mjx import checkpoint, lost_process
from hzd_mjx.checkpoint import CheckpointManager

NUM_GENERATIONS = 40
TINY = ["env.episode_steps=200", "es.population_size=4", "train.checkpoint_every=2", "train.keep_checkpoints=2",
        "train.backend=native", f"train.num_generations={NUM_GENERATIONS}"]
STOP_WITHIN_S = 60


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start(run_dir, env, num_processes: int, resume: bool = False, extra: tuple[str, ...] = ()) -> list[subprocess.Popen]:
    port = _free_port()
    command = [sys.executable, "-m", "hzd_mjx.train", "--no-progress", "--config", "smoke", "--run-dir", str(run_dir),
               *TINY, *extra, *(["--resume"] if resume else [])]
    if num_processes > 1:
        command += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(num_processes)]
    return [subprocess.Popen([*command, *(["--process-id", str(i)] if num_processes > 1 else [])], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for i in range(num_processes)]


def _finish(processes: list[subprocess.Popen], timeout_s: float = 300) -> list[tuple[int, str, str]]:
    """(exit status, stdout, stderr) of each process; kills them all if one is not done in timeout_s."""
    results = []
    try:
        for process in processes:
            out, err = process.communicate(timeout=timeout_s)
            results.append((process.returncode, out, err))
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()
    return results


def _wait_for_a_checkpoint(run_dir, processes: list[subprocess.Popen], timeout_s: float = 600) -> None:
    """Returns once run_dir holds a checkpoint; fails if a process ends first or none comes within timeout_s."""
    deadline = time.time() + timeout_s
    while not CheckpointManager(run_dir).generations() and time.time() < deadline:
        assert all(p.poll() is None for p in processes), _finish(processes)
        time.sleep(0.01)
    assert CheckpointManager(run_dir).generations(), f"no checkpoint within {timeout_s} s"


def _completed(processes: list[subprocess.Popen]) -> list[str]:
    results = _finish(processes)
    for status, out, err in results:
        assert status == 0, (out[-1500:], err[-1500:])
    return [out for _, out, _ in results]


@pytest.fixture(scope="module")
def env():
    return dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu")


@pytest.fixture(scope="module")
def straight(tmp_path_factory, env):
    """An uninterrupted two-process run's directory."""
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    _completed(_start(run_dir, env, 2))
    return run_dir


def _sha(run_dir) -> str:
    mean, _, metadata = checkpoint.load_params(run_dir)
    assert metadata["generation"] == NUM_GENERATIONS
    return checkpoint.params_sha256(mean)


@pytest.mark.slow  # 4 training processes
@pytest.mark.parametrize("victim", [1, 0], ids=["other", "coordinator"])
def test_a_killed_process_stops_the_other_with_one_line_and_resume_loses_nothing(tmp_path, env, straight, victim):
    run_dir = tmp_path / "run"
    processes = _start(run_dir, env, 2)
    _wait_for_a_checkpoint(run_dir, processes)
    processes[victim].send_signal(signal.SIGKILL)
    killed_at = time.time()
    (survivor,) = [p for i, p in enumerate(processes) if i != victim]
    status, out, err = _finish([survivor], timeout_s=STOP_WITHIN_S)[0]
    assert time.time() - killed_at < STOP_WITHIN_S
    _finish([processes[victim]])
    assert f"gen {NUM_GENERATIONS:5d}" not in out, "the run ended before the kill"
    assert status in (1, -signal.SIGABRT), (status, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[-3000:]
    assert re.fullmatch(rf"error: training stopped: process {victim} of 2 stopped answering \(.+\); this process "
                        rf"\({1 - victim}\) stops too\. Resume with the same commands plus --resume", lines[0]), lines[0]

    outs = _completed(_start(run_dir, env, 2, resume=True))
    assert re.search(r"resumed from generation \d+", outs[0])
    assert _sha(run_dir) == _sha(straight)  # bit for bit


@pytest.mark.slow  # 4 training processes
def test_a_signal_to_one_process_stops_both_at_the_same_generation(tmp_path, env, straight):
    run_dir = tmp_path / "run"
    processes = _start(run_dir, env, 2)
    _wait_for_a_checkpoint(run_dir, processes)
    processes[1].send_signal(signal.SIGTERM)  # Ctrl-C or SIGTERM reaches the process it was sent to only
    results = _finish(processes, timeout_s=STOP_WITHIN_S)
    for status, out, err in results:
        assert status == 0, (out[-1500:], err[-1500:])
    assert "stop requested on another process" in results[0][1]
    assert CheckpointManager(run_dir).generations()[-1] < NUM_GENERATIONS, "the run ended before the signal"

    _completed(_start(run_dir, env, 2, resume=True))
    assert _sha(run_dir) == _sha(straight)  # the checkpoint at the stop continues bit for bit


@pytest.mark.slow
def test_a_resume_with_another_process_count_says_how_the_population_is_split(tmp_path, env, straight):
    run_dir = tmp_path / "run"
    shutil.copytree(straight, run_dir)
    (out,) = _completed(_start(run_dir, env, 1, resume=True, extra=(f"train.num_generations={NUM_GENERATIONS + 2}",)))
    assert f"resumed from generation {NUM_GENERATIONS}" in out
    assert "--resume: the checkpoint was trained by 2 process(es), now 1: each evaluates 4 of the 4 members" in out
    assert CheckpointManager(run_dir).generations()[-1] == NUM_GENERATIONS + 2


@pytest.mark.slow
def test_a_two_process_run_records_the_whole_populations_metrics(tmp_path, env, straight):
    """metrics.jsonl of two processes holds what one process records for the same run: the whole population's
    returns, episode lengths and samples, not process 0's share."""
    generations = 6
    _completed(_start(tmp_path / "one", env, 1, extra=(f"train.num_generations={generations}",)))
    compared = ("generation", "mean_return", "max_return", "mean_length_steps", "samples", "diverged", "mean_episode_s")

    def records(run_dir):
        lines = (run_dir / "metrics.jsonl").read_text().splitlines()[:generations]
        return [{k: v for k, v in json.loads(line).items() if k in compared or k.startswith("reward/")} for line in lines]

    two, one = records(straight), records(tmp_path / "one")
    assert len(two) == len(one) == generations
    for record_two, record_one in zip(two, one):
        assert record_two.keys() == record_one.keys()
        for key in record_one:
            assert record_two[key] == pytest.approx(record_one[key], rel=1e-6, abs=1e-9), (record_one["generation"], key)


# What JAX 0.9.2's runtime wrote to fd 2 of process 1 when the coordinator (process 0) was SIGKILLed, shortened.
COORDINATOR_GONE = b"""W1222 13:05:06.198177    7895 preemption_sync_manager.cc:147] Failed to retrieve preemption notice from \
coordination service: UNAVAILABLE: Socket closed
Additional GRPC error information from remote target coordination_service while calling /tensorflow.CoordinationService/GetKeyValue:
E1222 13:05:06.198290    7895 coordination_service_agent.cc:281] Polled an error from coordination service (this can be \
an error from this or another task).
F1222 13:05:06.198296    7895 client.h:80] Terminating process because the JAX distributed service detected fatal \
errors. This most likely indicates that another task died; see the other task logs for more details. absl::Status: \
UNAVAILABLE: Failed to send RPC to coordination service. Either the leader task was preempted/died/restarted
*** Check failure stack trace: ***
    @     0x7f596294afa4  absl::lts_20250814::log_internal::LogMessage::SendToLog()
    @     0x7f595f1a59a1  xla::CoordinationServiceAgent::SetError()
"""
NO_HEARTBEAT = (b"E1222 13:04:54.153814    6308 coordination_service.cc:1681] Use error polling to propagate the following "
                b"error to all tasks: UNAVAILABLE: The following tasks are unhealthy (stopped sending heartbeats):\n1\n"
                b"F1222 13:04:54.156899    6319 client.h:80] Terminating process because the JAX distributed service "
                b"detected fatal errors.\n*** Check failure stack trace: ***\n")


def _filtered(data: bytes, me: int) -> str:
    filter_process = subprocess.run([sys.executable, "-I", lost_process.__file__, "2", str(me)], input=data,
                                    capture_output=True, timeout=60)
    assert filter_process.returncode == 0 and filter_process.stdout == b""
    return filter_process.stderr.decode()


def test_the_stderr_filter_turns_the_runtime_abort_report_into_one_line():
    progress = b"gen 3 \r gen 4 \rwarning: something else\n"
    out = _filtered(progress + COORDINATOR_GONE, me=1)
    assert out == progress.decode() + lost_process.describe(0, 2, 1, "the coordinator cannot be reached") + "\n"
    assert _filtered(NO_HEARTBEAT, me=0) == lost_process.describe(1, 2, 0, "no heartbeat") + "\n"


def test_the_stderr_filter_passes_everything_else_through():
    held = b"E1222 13:04:54.153814    6308 coordination_service.cc:1653] a runtime error that is not fatal\nmore\n"
    other = b"F1222 13:04:54.156899    6319 some_other_file.cc:80] another component's fatal error\n"
    data = b"line one\n" + held + b"line two\n" + other
    assert _filtered(data, me=0) == data.decode()
    said = lost_process.describe(1, 2, 0, "its connection closed").encode() + b"\n"  # the process said it already
    assert _filtered(said + NO_HEARTBEAT, me=0) == said.decode()
