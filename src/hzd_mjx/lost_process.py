"""A process of a multi-process run that stops answering: one line on every other process, not a hang or a dump.

Two ways a lost process shows on the others. A collective (the gather of fitness) fails at once with the
collectives' error: `es.distributed` raises `LostProcess`, and the entry point prints `describe(...)` and ends
the process without JAX's shutdown barrier, which would wait for the lost process. Or JAX's distributed runtime
notices first (the coordinator, process 0, is gone, or a process sent no heartbeat for
heartbeat_timeout_seconds) and aborts the process from C++ with a multi-line log and stack trace on fd 2.
`guard_stderr()` routes fd 2 through a small filter process (this file, run as a script) that passes
everything through unchanged except that report, which it replaces with the same one line.

Only the standard library is imported here: the filter process starts in milliseconds and holds little memory.
"""

from __future__ import annotations

import os
import re
import select
import signal
import subprocess
import sys
import time

# A runtime log line: glog's prefix (severity, MMDD hh:mm:ss.micros, thread id) and a source file of the
# distributed runtime. From such a line on, output is held back (at most _HOLD_S, unless the fatal report follows);
# until one comes, every byte passes through as it comes.
_RUNTIME_LINE = re.compile(rb"^[IWEF]\d{4} \d\d:\d\d:\d\d\.\d+\s+\d+ (?:coordination_service\w*|preemption_\w+|client|service)"
                           rb"\.(?:cc|h):\d+\]", re.MULTILINE)
_FATAL = b"Terminating process because the JAX distributed service detected fatal errors"
_HOLD_S = 3.0  # runtime lines not followed by the fatal report within this long are passed through
_COORDINATOR_GONE = re.compile(rb"Failed to send RPC to coordination service|leader task was preempted")
_NO_HEARTBEAT = re.compile(rb"Task (\d+) heartbeat timeout|stopped sending heartbeats\):\s*(\d+)")


class LostProcess(RuntimeError):
    """Another process of the run stopped answering; str() is the one line to print."""


def describe(lost: int | None, num_processes: int, me: int, reason: str) -> str:
    """The one line a surviving process prints. lost: the lost process's id, None where it is not known."""
    who = f"process {lost} of {num_processes}" if lost is not None else f"a process of {num_processes}"
    return (f"error: training stopped: {who} stopped answering ({reason}); this process ({me}) stops too. "
            "Resume with the same commands plus --resume")


def lost_from_collective(error: BaseException, num_processes: int, me: int) -> LostProcess | None:
    """A LostProcess for an error a collective raised when a peer's connection closed, else None (another error).

    With two processes the lost one is the other; with more, gloo's error does not say which."""
    text = str(error)
    if not re.search(r"Connection (?:closed|reset) by peer|Socket closed|Broken pipe|UNAVAILABLE", text):
        return None
    lost = 1 - me if num_processes == 2 else None
    return LostProcess(describe(lost, num_processes, me, "its connection closed"))


def describe_runtime_report(report: bytes, num_processes: int, me: int) -> str:
    """The one line for the distributed runtime's fatal report (the text it wrote to fd 2 before aborting)."""
    if _COORDINATOR_GONE.search(report):
        return describe(0, num_processes, me, "the coordinator cannot be reached")
    match = _NO_HEARTBEAT.search(report)
    if match:
        return describe(int(match.group(1) or match.group(2)), num_processes, me, "no heartbeat")
    return describe(None, num_processes, me, "JAX's distributed runtime reported it")


def guard_stderr(num_processes: int, me: int) -> None:
    """Routes this process's fd 2 through the filter (see the module docstring); call once, in the entry point.

    The filter ignores SIGINT and SIGTERM and ends when every writer of the pipe has closed it (this process and
    the children that inherited its stderr)."""
    read_fd, write_fd = os.pipe()
    stderr_copy = os.dup(2)
    # -I: only the standard library, and this file's folder (which holds a module named `types`) not on sys.path.
    subprocess.Popen([sys.executable, "-I", os.path.abspath(__file__), str(num_processes), str(me)],
                     stdin=read_fd, stderr=stderr_copy, close_fds=True)
    os.close(read_fd)
    os.close(stderr_copy)
    sys.stderr.flush()
    os.dup2(write_fd, 2)
    os.close(write_fd)


def _filter(num_processes: int, me: int, source: int = 0, sink: int = 2) -> None:
    """Copies `source` to `sink` until end of file, replacing the runtime's fatal report by the one line."""
    held: bytearray | None = None  # runtime lines (and what followed them) not yet passed through
    deadline = 0.0
    fatal = said = False
    while True:
        timeout = max(deadline - _now(), 0.0) if held is not None and not fatal else None
        if not select.select([source], [], [], timeout)[0]:  # held lines not followed by a fatal report
            _write(sink, bytes(held))
            held = None
            continue
        chunk = os.read(source, 65536)
        if not chunk:
            break
        if held is None:
            match = _RUNTIME_LINE.search(chunk)
            passed, rest = (chunk[: match.start()], chunk[match.start():]) if match else (chunk, b"")
            said = said or b"stopped answering" in passed
            if passed:
                _write(sink, passed)
            if not rest:
                continue
            held, deadline = bytearray(), _now() + _HOLD_S
            chunk = rest
        held += chunk
        fatal = fatal or _FATAL in held
    if fatal and not said:
        _write(sink, (describe_runtime_report(bytes(held), num_processes, me) + "\n").encode())
    elif held is not None and not fatal:
        _write(sink, bytes(held))


def _now() -> float:
    return time.monotonic()


def _write(sink: int, data: bytes) -> None:
    try:
        os.write(sink, data)
    except OSError:  # the reader is gone: keep draining, so that the writers never block
        pass


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C and SIGTERM stop the trainer, which ends this
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _filter(int(sys.argv[1]), int(sys.argv[2]))
