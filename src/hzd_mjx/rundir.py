"""The files of a training run directory, by name, their readers and the checks that keep runs apart:
no JAX, no backends.

    RUN_DIR/config.yaml     the resolved config (`config.save_config`)
    RUN_DIR/metrics.jsonl   one JSON record per generation, appended (a resumed run appends again)
    RUN_DIR/gates.jsonl     one JSON record per gate (`gates`)
    RUN_DIR/gen_NNNNNN/     a checkpoint (`checkpoint.CheckpointManager`)
    RUN_DIR/best/           the best gated checkpoint (`gates`), which pruning never removes

One directory holds one run: a fresh start refuses a directory that holds any of these (`check_fresh`), and a
resume checks the records it will append to (`check_records`): a torn last line (an interrupted write) is
removed and said, anything else damaged stops the resume with one line.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import time

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.yaml"
GATES_FILE = "gates.jsonl"
BEST_DIR = "best"
# A checkpoint, complete or damaged or moved aside as damaged (gen_000120.damaged-<time>); orbax's temporaries of
# an interrupted write (gen_000120.orbax-checkpoint-tmp-...) are no part of a run.
_CHECKPOINT = re.compile(r"gen_\d{6}(\.damaged-.*)?$")


class RunDirError(ValueError):
    """A run directory cannot be used as asked; the message is one line naming the directory or file."""


def run_contents(run_dir: str | pathlib.Path) -> list[str]:
    """What of a run `run_dir` holds, as names: config.yaml, metrics.jsonl, gates.jsonl, best/, gen_NNNNNN/ (a
    checkpoint, complete or not, or a damaged one moved aside); [] for a missing or empty directory."""
    run_dir = pathlib.Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = [name for name in (CONFIG_FILE, METRICS_FILE, GATES_FILE) if (run_dir / name).exists()]
    if (run_dir / BEST_DIR).exists():
        found.append(f"{BEST_DIR}/")
    checkpoints = sorted(child.name for child in run_dir.iterdir() if _CHECKPOINT.match(child.name))
    if checkpoints:
        found.append(f"{checkpoints[-1]}/" if len(checkpoints) == 1 else f"{len(checkpoints)} gen_*/ checkpoints")
    return found


def check_fresh(run_dir: str | pathlib.Path) -> None:
    """Raises RunDirError if run_dir already holds a run (`run_contents`): a fresh start never writes into it."""
    found = run_contents(run_dir)
    if found:
        raise RunDirError(f"--run-dir {run_dir} already holds a run ({', '.join(found)}); pass --resume to continue it, "
                          "or choose another --run-dir")


def _check_jsonl(path: pathlib.Path, required: str) -> str | None:
    """Checks that every line of path is a JSON object with the key `required`. A torn last line (no newline
    at its end, not JSON) is cut off, and the returned message says so; any other bad line raises RunDirError."""
    if not path.exists():
        return None
    data = path.read_bytes()
    lines = data.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    repaired = None
    if tail.strip():
        try:
            json.loads(tail)
            lines.append(tail)
        except ValueError:
            keep = len(data) - len(tail)
            with open(path, "r+b") as file:
                file.truncate(keep)
                os.fsync(file.fileno())
            repaired = f"{path}: removed its torn last line ({len(tail)} bytes, an interrupted write)"
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except ValueError:
            record = None
        if not isinstance(record, dict) or required not in record:
            raise RunDirError(f"{path}: line {number} is not a record with a {required!r} (the file is damaged; "
                              "restore it, or start a new run in another --run-dir)")
    return repaired


def set_aside_unsaved_metrics(run_dir: str | pathlib.Path) -> str | None:
    """Where a run died before its first checkpoint, its metrics.jsonl holds generations that no state was saved
    for; a resume starts that run again from generation 0. Renames the file to metrics.jsonl.unsaved-<time>
    (nothing is deleted, and metrics.jsonl holds one run's generations once) and says so; None if there is none."""
    path = pathlib.Path(run_dir) / METRICS_FILE
    if not path.exists():
        return None
    aside = path.with_name(f"{METRICS_FILE}.unsaved-{time.strftime('%Y%m%d-%H%M%S')}")
    path.rename(aside)
    return f"{path}: generations never saved in a checkpoint, moved to {aside.name}"


def check_records(run_dir: str | pathlib.Path) -> list[str]:
    """Checks metrics.jsonl and gates.jsonl before a resume appends to them; returns what was repaired (a torn
    last line removed), one message a file. Raises RunDirError naming the file and line of any other damage."""
    run_dir = pathlib.Path(run_dir)
    repairs = [_check_jsonl(run_dir / name, "generation") for name in (METRICS_FILE, GATES_FILE)]
    return [message for message in repairs if message]


def read_metrics(run_dir: str | pathlib.Path) -> list[dict]:
    """The metrics records of a run directory, in generation order (later lines win on resume).

    Raises ValueError naming the file and line if a line is not a JSON record with a generation.
    """
    path = pathlib.Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    by_generation = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            try:
                record = json.loads(line)
                by_generation[record["generation"]] = record
            except (ValueError, KeyError, TypeError):
                raise ValueError(f"{path}: line {number} is not a metrics record") from None
    return [by_generation[g] for g in sorted(by_generation)]
