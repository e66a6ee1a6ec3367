"""TensorBoard scalars written synchronously: RUN_DIR/tensorboard/events.out.tfevents.* without a writer thread.

tensorboardX's SummaryWriter writes from a thread and closes at exit; on a full disk that thread dies with a
traceback, the run blocks on its queue, and the exit hook prints another. Here every write happens in the
caller's thread, so a write error is raised to the caller (and reported in one line), and nothing runs at exit.

    writer = ScalarWriter(run_dir / "tensorboard")
    writer.add_scalar("mean_return", 12.5, step=3)
    writer.flush()      # raises OSError if the events cannot be written
    writer.close()
"""

from __future__ import annotations

import pathlib
import socket
import time

from tensorboardX.proto import event_pb2
from tensorboardX.record_writer import RecordWriter
from tensorboardX.summary import scalar


class ScalarWriter:
    """One events file in `log_dir` (created), written and flushed in the calling thread."""

    def __init__(self, log_dir: str | pathlib.Path):
        log_dir = pathlib.Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        self._records = RecordWriter(str(log_dir / f"events.out.tfevents.{time.time():.0f}.{socket.gethostname()}"))
        self._write(event_pb2.Event(wall_time=time.time(), file_version="brain.Event:2"))

    def _write(self, event: event_pb2.Event) -> None:
        self._records.write(event.SerializeToString())

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self._write(event_pb2.Event(wall_time=time.time(), step=int(step), summary=scalar(tag, value)))

    def flush(self) -> None:
        self._records.flush()

    def close(self) -> None:
        """Closes the file, also when its last events cannot be written (then raises OSError)."""
        self._records.close()
