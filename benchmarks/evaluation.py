"""Evaluation's wall time: the built-in suite with both ticks, and what recording costs the numba kernel.

    python benchmarks/evaluation.py                               # everything below, the shipped policy
    python benchmarks/evaluation.py --ticks numba --plans quick   # one figure
    python benchmarks/evaluation.py --json evaluation.json

Plans:
  quick   `python -m hzd_mjx.evaluate --quick`: every built-in scenario and the limit cycles.
  full    the whole suite: also the push search (4 directions, 1 N) and the Floquet analysis (numba tick
          only: the JAX tick's full plan skips it).
Each plan and tick runs as the command a user types, in a fresh process (imports, compiles and files
included); the wall time of the command and the suite's own (report.json "run") are reported, with
every scenario's fell / tracking errors and the largest pushes, so the two ticks can be compared.

Recording: the built-in scenarios as one batch on the numba kernel, every control tick recorded
(`runner.simulate_batch`) against the same rollouts with nothing recorded (`runner.survives_batch`),
--repeats times in alternating order; the ratio of the medians is the recorded run's speed.

Sensitivity: how far a scenario's scores move under rounding-level changes, the floor under any agreement
of two implementations. The policy with 1 % of its parameters moved one float32 ulp, --nudges times
(seeded), on the numba kernel: fell and the tracking errors of each run, for --sensitivity-scenarios.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "checkpoints" / "cassie_walk"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(SHIPPED), help="checkpoint or run directory (default: shipped)")
    parser.add_argument("--ticks", nargs="+", choices=("numba", "jax"), default=["numba", "jax"])
    parser.add_argument("--plans", nargs="+", choices=("quick", "full"), default=["quick", "full"])
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the recording measurement (0: skip it)")
    parser.add_argument("--nudges", type=int, default=12, help="nudged policies of the sensitivity measure (0: skip)")
    parser.add_argument("--sensitivity-scenarios", nargs="+", default=["fixed_speed", "varying_speed"])
    parser.add_argument("--json", metavar="FILE", help="write the rows as a JSON list")
    args = parser.parse_args(argv)
    if args.repeats < 0 or args.nudges < 0:
        parser.error("--repeats and --nudges must be >= 0")
    return args


def run_plan(checkpoint: str, tick: str, plan: str) -> dict:
    """One `python -m hzd_mjx.evaluate` command; its wall time and the report's figures."""
    with tempfile.TemporaryDirectory(prefix="hzd-eval-bench-") as out:
        command = [sys.executable, "-m", "hzd_mjx.evaluate", "--checkpoint", checkpoint, "--out", out,
                   "--tick", tick, "--no-progress"] + (["--quick"] if plan == "quick" else [])
        if tick == "jax" and plan == "full":
            command += ["--skip", "floquet"]
        start = time.perf_counter()
        completed = subprocess.run(command, capture_output=True, text=True)
        wall_s = time.perf_counter() - start
        if completed.returncode not in (0, 1):
            raise RuntimeError(f"{' '.join(command)} exited {completed.returncode}: {completed.stderr[-2000:]}")
        report = json.loads((pathlib.Path(out) / "report.json").read_text())
    scenarios = {name: {"fell": entry.get("fell"), "vx_mps": (entry.get("tracking_error") or {}).get("vx_mps"),
                        "vy_mps": (entry.get("tracking_error") or {}).get("vy_mps")}
                 for name, entry in report["scenarios"].items()}
    return {"measure": "suite", "tick": tick, "plan": plan, "command_wall_s": round(wall_s, 2),
            "suite_wall_s": report["run"]["wall_s"], "run": report["run"], "scenarios": scenarios,
            "max_push_N": report["max_push_N"], "floquet_max_abs": report["floquet_max_abs"],
            "errors": report["errors"]}


def measure_recording(checkpoint: str, repeats: int) -> dict:
    """Recorded against unrecorded rollouts of the built-in scenarios, one batch each, on the numba kernel."""
    import numpy as np

    from hzd_mjx import checkpoint as checkpoint_lib, config as config_lib
    from hzd_mjx.evaluate import runner, scenarios, suite

    theta, config_dict, _ = checkpoint_lib.load_params(checkpoint)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    chosen = list(scenarios.builtin_scenarios().values())
    theta = np.asarray(theta)
    measures = {"recorded": lambda: runner.simulate_batch(chosen, theta, config),
                "unrecorded": lambda: runner.survives_batch(chosen, theta, config)}
    for measure in measures.values():  # compile and warm up
        measure()
    times: dict[str, list[float]] = {name: [] for name in measures}
    for repeat in range(repeats):
        for name in (list(measures) if repeat % 2 == 0 else list(measures)[::-1]):
            start = time.perf_counter()
            measures[name]()
            times[name].append(time.perf_counter() - start)
    recorded, unrecorded = statistics.median(times["recorded"]), statistics.median(times["unrecorded"])
    return {"measure": "recording", "batch": len(chosen), "simulated_s": sum(s.duration_s for s in chosen),
            "recorded_s": round(recorded, 3), "unrecorded_s": round(unrecorded, 3),
            "speed_ratio": round(unrecorded / recorded, 4), "repeats": repeats,
            "times_s": {name: [round(t, 3) for t in values] for name, values in times.items()}}


def measure_sensitivity(checkpoint: str, names: list[str], num_nudges: int) -> list[dict]:
    """Scores of each scenario for num_nudges policies with 1 % of the parameters one float32 ulp away."""
    import numpy as np

    from hzd_mjx import checkpoint as checkpoint_lib, config as config_lib
    from hzd_mjx.evaluate import runner, scenarios, suite

    theta, config_dict, _ = checkpoint_lib.load_params(checkpoint)
    config = suite.eval_config(config_lib.from_dict(config_dict))
    theta = np.asarray(theta, np.float32)
    rng = np.random.default_rng(0)
    nudged = []
    for _ in range(num_nudges):
        direction = np.where(rng.random(theta.shape) < 0.5, np.inf, -np.inf).astype(np.float32)
        nudged.append(np.where(rng.random(theta.shape) < 0.01, np.nextafter(theta, direction), theta))
    builtin = scenarios.builtin_scenarios()
    rows = []
    for name in names:
        runs = runner.simulate_batch([builtin[name]] * num_nudges, np.stack(nudged), config)
        entries = [suite.summarize(builtin[name], traj) for traj in runs]
        vx = [e["tracking_error"]["vx_mps"] for e in entries if e["tracking_error"]["vx_mps"] is not None]
        vy = [e["tracking_error"]["vy_mps"] for e in entries if e["tracking_error"]["vy_mps"] is not None]
        rows.append({"measure": "sensitivity", "scenario": name, "nudges": num_nudges,
                     "fell": sum(e["fell"] for e in entries), "vx_mps": vx, "vy_mps": vy,
                     "vx_spread_mps": max(vx) - min(vx), "vy_spread_mps": max(vy) - min(vy)})
    return rows


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rows = []
    for plan in args.plans:
        for tick in args.ticks:
            row = run_plan(args.checkpoint, tick, plan)
            rows.append(row)
            print(f"{plan:5s} {tick:5s} command {row['command_wall_s']:8.1f} s  suite {row['suite_wall_s']:8.1f} s  "
                  f"max push {row['max_push_N']}  floquet {row['floquet_max_abs']}", flush=True)
    if args.repeats:
        row = measure_recording(args.checkpoint, args.repeats)
        rows.append(row)
        print(f"recording: {row['recorded_s']:.2f} s recorded, {row['unrecorded_s']:.2f} s not "
              f"(speed ratio {row['speed_ratio']:.3f}, {row['batch']} scenarios, {row['repeats']} repeats)")
    if args.nudges:
        for row in measure_sensitivity(args.checkpoint, args.sensitivity_scenarios, args.nudges):
            rows.append(row)
            print(f"sensitivity {row['scenario']}: {row['fell']}/{row['nudges']} fell, vx error "
                  f"{min(row['vx_mps']):.4f}-{max(row['vx_mps']):.4f}, vy error {min(row['vy_mps']):.4f}-"
                  f"{max(row['vy_mps']):.4f} m/s")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
