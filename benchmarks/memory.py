"""Resident memory of a long training run: does the trainer leak over hundreds of generations with gates?

    python benchmarks/memory.py --generations 300 --json memory.json
    python benchmarks/memory.py --generations 40 --gate-every 10 --config smoke      # a quick look

Runs `python -m hzd_mjx.train --config CONFIG` (default smoke, with gates every --gate-every generations) in a
fresh run directory as a subprocess and samples, every --interval seconds, the resident set size (VmRSS, from
/proc: Linux only) of the trainer process and of its gate processes, and the number of generations in its
metrics.jsonl. Reported: the trainer's RSS at generation 20 and at the end, the growth between them (relative),
the peak, and the largest gate process. Growth above 10 % between generation 20 and the end would be a leak.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

FROM_GENERATION = 20


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="smoke", help="preset or YAML (default smoke)")
    parser.add_argument("--generations", type=int, default=300, help="generations to train (default 300)")
    parser.add_argument("--gate-every", type=int, default=25, help="train.gate_every (0: no gates; default 25)")
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between samples")
    parser.add_argument("--json", help="write the samples and the summary here")
    parser.add_argument("overrides", nargs="*", help="more KEY=VALUE overrides for the run")
    args = parser.parse_args(argv)
    if args.generations <= FROM_GENERATION:
        parser.error(f"--generations must be > {FROM_GENERATION}")
    if args.gate_every < 0 or args.interval <= 0:
        parser.error("--gate-every must be >= 0 and --interval > 0")
    if not pathlib.Path("/proc/self/status").exists():
        parser.error("needs /proc (Linux) to read resident memory")
    return args


def rss_mb(pid: int) -> float | None:
    """VmRSS of pid in MB, None once it is gone."""
    try:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (OSError, ValueError):
        return None
    return None


def children(pid: int) -> list[int]:
    try:
        text = pathlib.Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def generations_done(run_dir: pathlib.Path) -> int:
    try:
        return sum(1 for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip())
    except OSError:
        return 0


def measure(args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory(prefix="hzd_memory_") as tmp:
        run_dir = pathlib.Path(tmp) / "run"
        command = [sys.executable, "-m", "hzd_mjx.train", "--config", args.config, "--no-progress", "--run-dir",
                   str(run_dir), f"train.num_generations={args.generations}", f"train.gate_every={args.gate_every}",
                   *args.overrides]
        start = time.time()
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples, gate_peak = [], 0.0
        while process.poll() is None:
            trainer = rss_mb(process.pid)
            gates = [rss_mb(child) or 0.0 for child in children(process.pid)]
            gate_peak = max([gate_peak, *gates])
            if trainer is not None:
                samples.append({"t_s": round(time.time() - start, 1), "generation": generations_done(run_dir),
                                "trainer_mb": round(trainer, 1), "gate_mb": round(sum(gates), 1)})
            time.sleep(args.interval)
        stderr = process.stderr.read()
        if process.returncode != 0:
            raise SystemExit(f"memory: the training run failed (exit {process.returncode}): {stderr.strip()[-500:]}")
        num_gates = sum(1 for line in (run_dir / "gates.jsonl").read_text().splitlines()) if (run_dir / "gates.jsonl").exists() else 0
    at = [s for s in samples if s["generation"] >= FROM_GENERATION]
    first, last = at[0]["trainer_mb"], at[-1]["trainer_mb"]
    return {"config": args.config, "generations": args.generations, "gate_every": args.gate_every, "gates_run": num_gates,
            "wall_s": round(time.time() - start, 1), f"trainer_mb_at_{FROM_GENERATION}": first, "trainer_mb_at_end": last,
            "growth": round((last - first) / first, 4), "trainer_peak_mb": max(s["trainer_mb"] for s in samples),
            "gate_peak_mb": round(gate_peak, 1), "samples": samples}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    row = measure(args)
    print(json.dumps({k: v for k, v in row.items() if k != "samples"}, indent=1))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(row, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
