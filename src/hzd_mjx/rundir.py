"""The files of a training run directory, by name, and their readers: no JAX, no backends.

    RUN_DIR/config.yaml     the resolved config (`config.save_config`)
    RUN_DIR/metrics.jsonl   one JSON record per generation, appended (a resumed run appends again)
    RUN_DIR/gen_NNNNNN/     a checkpoint (`checkpoint.CheckpointManager`)
    RUN_DIR/best/           the best gated checkpoint (`gates`), which pruning never removes
"""

from __future__ import annotations

import json
import pathlib

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.yaml"
BEST_DIR = "best"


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
