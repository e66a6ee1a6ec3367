"""Gates: the paper's gate suite run on a training run's checkpoints, beside the training.

Every `train.gate_every` generations (at a checkpoint) the newest checkpoint is evaluated on `PAPER_SUITE`
(`hzd_mjx.evaluate.suite.evaluate`: the full model at the paper's rates, no analyses) in a second process
('spawn'), one at a time: a checkpoint that comes due while a gate runs waits for it, and only the newest
waiting one goes. Results go to RUN_DIR/gates.jsonl, one JSON line per gate: generation, passed, num_pass,
num_total, score, scenarios (per scenario: pass, fell, survived_s, vx_error_mps, vy_error_mps), wall_s,
best (whether it became best/); a gate that fails to run writes its generation and `error` instead.

RUN_DIR/best/ is a copy of the best checkpoint so far (a checkpoint directory: `--checkpoint RUN/best`),
replaced by renaming a complete copy into place. Best is the highest `score`, compared as a tuple:
    [number of scenarios that meet their targets,
     mean over the scenarios of survived_s / duration_s,
     minus the mean over the targets of (tracking error / its limit), each capped at 10 (10 with no error)]
so a checkpoint that passes every scenario beats any that does not, and before any passes, more passing
scenarios, then longer survival, then closer tracking win.

With `train.gate_randomize` N > 0 the gate also runs `fixed_speed` on N randomized models (the evaluation's
ranges, `evaluate.robustness.EVAL_RANDOMIZE`, seed `train.gate_randomize_seed`): one more entry,
`ROBUST_ENTRY`, which passes when the survival rate is at least `train.gate_survival`; it counts in num_pass
and num_total, and its survival rate counts as its survived fraction in the score.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import pathlib
import shutil
import signal
import threading
import time
from typing import Callable, NamedTuple

from hzd_mjx import rundir

GATES_FILE = rundir.GATES_FILE
BEST_DIR = rundir.BEST_DIR
STAGING_DIR = "gate_tmp"  # snapshots of checkpoints waiting for or under a gate (pruning cannot touch them)
MAX_ERROR_RATIO = 10.0


class Target(NamedTuple):
    """What one scenario must meet: no fall, and tracking errors (m/s, per-step mean) below the limits set."""

    max_vx_error_mps: float | None = None
    max_vy_error_mps: float | None = None


# The paper's targets (issue 9; checkpoints/cassie_walk/TRAINING.md): every scenario without a fall, and
PAPER_SUITE: dict[str, Target] = {
    "fixed_speed": Target(max_vx_error_mps=0.1),
    "varying_speed": Target(),
    **{f"speed_vx_{vx:+.1f}": Target(max_vx_error_mps=0.1, max_vy_error_mps=0.15) for vx in (-0.5, 0.0, 0.5, 1.0)},
    **{f"speed_vy_{vy:+.1f}": Target(max_vx_error_mps=0.15, max_vy_error_mps=0.1) for vy in (-0.3, 0.3)},
    "push_forward_40N_vx_+0.0": Target(),
    "push_forward_40N_vx_+0.5": Target(),
    "push_backward_45N_vx_+0.0": Target(),
    "push_backward_45N_vx_+0.5": Target(),
}


ROBUST_SCENARIO = "fixed_speed"  # the scenario the robustness check runs on randomized models
ROBUST_ENTRY = "randomized_fixed_speed"  # its entry among a gate record's scenarios


def judge(scenario_reports: dict[str, dict], targets: dict[str, Target] = PAPER_SUITE,
          randomized: dict | None = None) -> dict:
    """report["scenarios"] of `suite.evaluate` -> passed, num_pass, num_total, score, per-scenario figures.

    A scenario missing from the report (its simulation failed) fails with survived fraction 0. randomized:
    the robustness check, {"survival_rate", "num_models", "required"} (None: no check), judged as the entry
    ROBUST_ENTRY, which passes at survival_rate >= required."""
    scenarios, survived, ratios = {}, [], []
    for name, target in targets.items():
        entry = scenario_reports.get(name)
        if entry is None:
            scenarios[name] = {"pass": False, "missing": True}
            survived.append(0.0)
            ratios += [MAX_ERROR_RATIO] * sum(limit is not None for limit in target)
            continue
        errors = entry.get("tracking_error") or {}
        ok = not entry["fell"]
        for component, limit in (("vx_mps", target.max_vx_error_mps), ("vy_mps", target.max_vy_error_mps)):
            if limit is None:
                continue
            error = errors.get(component)
            ok = ok and error is not None and error < limit
            ratios.append(MAX_ERROR_RATIO if error is None else min(error / limit, MAX_ERROR_RATIO))
        duration = float(entry.get("duration_s") or 0.0)
        survived.append(min(float(entry["survived_s"]) / duration, 1.0) if duration > 0 else 0.0)
        scenarios[name] = {"pass": bool(ok), "fell": bool(entry["fell"]), "survived_s": float(entry["survived_s"]),
                           "vx_error_mps": errors.get("vx_mps"), "vy_error_mps": errors.get("vy_mps")}
    if randomized is not None:
        rate = float(randomized["survival_rate"])
        scenarios[ROBUST_ENTRY] = {"pass": rate >= randomized["required"], "survival_rate": rate,
                                   "num_models": int(randomized["num_models"]), "required": randomized["required"]}
        survived.append(rate)
    num_pass = sum(s["pass"] for s in scenarios.values())
    score = [num_pass, round(sum(survived) / len(survived), 6), round(-sum(ratios) / max(len(ratios), 1), 6)]
    return {"passed": num_pass == len(scenarios), "num_pass": num_pass, "num_total": len(scenarios), "score": score,
            "scenarios": scenarios}


def run_gate(checkpoint_dir: str, num_threads: int = 1) -> dict:
    """Evaluates one checkpoint directory on PAPER_SUITE in this process -> a gates.jsonl record."""
    start = time.perf_counter()
    from hzd_mjx import checkpoint, config as config_lib
    from hzd_mjx.evaluate import scenarios, suite

    mean, config_dict, metadata = checkpoint.load_params(checkpoint_dir)
    config = config_lib.from_dict(config_dict)
    builtin = scenarios.builtin_scenarios()
    report = suite.evaluate(mean, config, [builtin[name] for name in PAPER_SUITE], analyses=set(),
                            num_threads=num_threads)
    randomized = None
    if config.train.gate_randomize > 0:
        robust = suite.evaluate(mean, config, [builtin[ROBUST_SCENARIO]], analyses=set(), num_threads=num_threads,
                                randomize_models=config.train.gate_randomize,
                                randomize_seed=config.train.gate_randomize_seed)
        randomized = {"survival_rate": robust["randomized"][ROBUST_SCENARIO]["survival_rate"],
                      "num_models": config.train.gate_randomize, "required": config.train.gate_survival}
    return {"generation": int(metadata["generation"]), **judge(report["scenarios"], randomized=randomized),
            "wall_s": round(time.perf_counter() - start, 3)}


def _die_with_parent(parent_pid: int) -> None:
    """Ends this process when the trainer that started it is gone, however it ended (a SIGKILL included): on
    Linux the kernel's parent-death signal, and everywhere a daemon thread that polls the parent's pid."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the thread below alone
        pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)
    threading.Thread(target=watch, daemon=True).start()


def _gate_process(gate_fn: Callable[[str], dict], checkpoint_dir: str, result_path: str, log_path: str,
                  parent_pid: int) -> None:
    """The second process: runs gate_fn(checkpoint_dir), writes its record (or the error) to result_path. It
    ignores the terminal's Ctrl-C (the trainer decides when a gate stops) and ends with the trainer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    try:
        record = gate_fn(checkpoint_dir)
    except Exception as error:  # noqa: BLE001 - reported as a gates.jsonl line, training goes on
        record = {"error": f"{type(error).__name__}: {' '.join(str(error).split())[:300]}"}
    tmp = pathlib.Path(result_path + ".tmp")
    tmp.write_text(json.dumps(record))
    tmp.rename(result_path)


def score_key(record: dict) -> tuple:
    return tuple(record["score"]) if "score" in record else (-1,)


def replace_best(run_dir: pathlib.Path, snapshot: pathlib.Path) -> pathlib.Path:
    """Moves a complete checkpoint copy `snapshot` into place as run_dir/best (renames only)."""
    best = run_dir / BEST_DIR
    new = run_dir / f"{BEST_DIR}.new"
    old = run_dir / f"{BEST_DIR}.old"
    for stale in (new, old):
        if stale.exists():
            shutil.rmtree(stale)
    snapshot.rename(new)
    if best.exists():
        best.rename(old)
    new.rename(best)
    if old.exists():
        shutil.rmtree(old)
    return best


def read_gates(run_dir: str | pathlib.Path) -> list[dict]:
    path = pathlib.Path(run_dir) / GATES_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class GateRunner:
    """Runs gates on a run directory's checkpoints, one at a time, in a spawned process.

        runner = GateRunner(run_dir)
        runner.submit(checkpoint_dir)   # at a checkpoint; returns at once
        runner.poll()                   # after each generation: the records of gates that finished
        runner.finish()                 # at the end: waits for the running gate and the newest waiting one

    gate_fn(checkpoint_dir) -> record runs in the second process (a module-level function, for 'spawn');
    in_process=True runs it at submit instead (tests). A gate process that crashes, is killed or runs longer
    than timeout_s (`train.gate_timeout_s`; then stopped) gives a record with `error` and passed false; the
    next checkpoint is gated as usual. The gate process never outlives the trainer (`_die_with_parent`)."""

    def __init__(self, run_dir: str | pathlib.Path, gate_fn: Callable[[str], dict] = run_gate, in_process: bool = False,
                 timeout_s: float = 1800.0):
        self.run_dir = pathlib.Path(run_dir)
        self.gate_fn = gate_fn
        self.in_process = in_process
        self.timeout_s = float(timeout_s)
        self.staging = self.run_dir / STAGING_DIR
        self._context = multiprocessing.get_context("spawn")
        self._running: tuple[multiprocessing.process.BaseProcess, int, pathlib.Path] | None = None
        self._waiting: tuple[int, pathlib.Path] | None = None
        previous = read_gates(self.run_dir)
        scored = [r for r in previous if "score" in r]
        self.best = max(scored, key=score_key) if scored else None
        self.last = previous[-1] if previous else None
        self.submitted = {int(r["generation"]) for r in previous if "generation" in r}
        if self.staging.exists():  # snapshots of an interrupted run: their gates never reported
            shutil.rmtree(self.staging)

    @property
    def passed(self) -> bool:
        return self.best is not None and bool(self.best.get("passed"))

    def status(self) -> str:
        """'11/12 pass', 'error', or '-' before the first gate; ' (running)' while one runs."""
        if self.last is None:
            text = "-"
        elif "error" in self.last:
            text = "error"
        else:
            text = f"{self.last['num_pass']}/{self.last['num_total']} pass"
        return text + (" (running)" if self._running is not None else "")

    def submit(self, checkpoint_dir: str | pathlib.Path, generation: int) -> list[dict]:
        """Snapshots the checkpoint and runs its gate now if none runs, else makes it the one waiting."""
        if generation in self.submitted:
            return []
        self.submitted.add(generation)
        self.staging.mkdir(parents=True, exist_ok=True)
        snapshot = self.staging / pathlib.Path(checkpoint_dir).name
        if snapshot.exists():
            shutil.rmtree(snapshot)
        shutil.copytree(checkpoint_dir, snapshot)
        if self._waiting is not None:  # an older checkpoint still waiting: skipped
            shutil.rmtree(self._waiting[1], ignore_errors=True)
        self._waiting = (generation, snapshot)
        return self.poll()

    def poll(self) -> list[dict]:
        """The records of gates that finished since the last call (written to gates.jsonl); starts the waiting one."""
        finished = []
        if self._running is not None:
            if not self._running[0].is_alive():
                finished.append(self._collect())
            elif time.perf_counter() - self._started > self.timeout_s:
                _stop(self._running[0])
                finished.append(self._collect(f"gate timed out after {self.timeout_s:g} s (train.gate_timeout_s) and was stopped"))
        if self._running is None and self._waiting is not None:
            generation, snapshot = self._waiting
            self._waiting = None
            if self.in_process:
                try:
                    record = self.gate_fn(str(snapshot))
                except Exception as error:  # noqa: BLE001
                    record = {"error": f"{type(error).__name__}: {' '.join(str(error).split())[:300]}"}
                finished.append(self._report(generation, snapshot, record, time.perf_counter()))
            else:
                result = snapshot.with_suffix(".json")
                process = self._context.Process(target=_gate_process, daemon=True,
                                                args=(self.gate_fn, str(snapshot), str(result), str(snapshot.with_suffix(".log")),
                                                      os.getpid()))
                process.start()
                self._running = (process, generation, snapshot)
                self._started = time.perf_counter()
        return finished

    def _collect(self, error: str | None = None) -> dict:
        process, generation, snapshot = self._running
        process.join()
        self._running = None
        result = snapshot.with_suffix(".json")
        if error is not None:
            record = {"error": error}
        elif result.exists():
            record = json.loads(result.read_text())
        else:
            log = snapshot.with_suffix(".log")
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
            record = {"error": f"gate process exited with code {process.exitcode}" + (f": {tail[0][:300]}" if tail else "")}
        for path in (result, snapshot.with_suffix(".log")):
            path.unlink(missing_ok=True)
        return self._report(generation, snapshot, record, self._started)

    def _report(self, generation: int, snapshot: pathlib.Path, record: dict, started: float) -> dict:
        record = {"generation": generation, **{k: v for k, v in record.items() if k != "generation"}}
        if "error" in record:
            record["passed"] = False
        record.setdefault("wall_s", round(time.perf_counter() - started, 3))
        record["best"] = "score" in record and (self.best is None or score_key(record) > score_key(self.best))
        if record["best"]:
            replace_best(self.run_dir, snapshot)
            self.best = record
        else:
            shutil.rmtree(snapshot, ignore_errors=True)
        with open(self.run_dir / GATES_FILE, "a") as file:
            file.write(json.dumps(record) + "\n")
        self.last = record
        return record

    def finish(self, wait: bool = True) -> list[dict]:
        """Waits for the running gate, then runs the waiting one (wait=False: stops the running one instead)."""
        finished = []
        while self._running is not None or self._waiting is not None:
            if self._running is not None:
                if not wait:
                    _stop(self._running[0])
                    shutil.rmtree(self._running[2], ignore_errors=True)
                    for suffix in (".json", ".log"):
                        self._running[2].with_suffix(suffix).unlink(missing_ok=True)
                    self._running = None
                    break
                remaining = self.timeout_s - (time.perf_counter() - self._started)
                self._running[0].join(max(remaining, 0.0) + 0.05)  # poll stops it once it is over time
            finished += self.poll()
        if self._waiting is not None:
            shutil.rmtree(self._waiting[1], ignore_errors=True)
            self._waiting = None
        if self.staging.exists() and not any(self.staging.iterdir()):
            self.staging.rmdir()
        return finished


def _stop(process: multiprocessing.process.BaseProcess, grace_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL after grace_s; returns once the process is gone."""
    process.terminate()
    process.join(grace_s)
    if process.is_alive():
        process.kill()
        process.join()


def describe_best(run_dir: str | pathlib.Path, runner: GateRunner) -> str | None:
    """The closing line: best/'s gate and the command that evaluates it; None without a best/."""
    if runner.best is None:
        return None
    run_dir = pathlib.Path(run_dir)
    best = runner.best
    outcome = "passes the gate suite" if best["passed"] else f"{best['num_pass']}/{best['num_total']} pass"
    return (f"best: generation {best['generation']} ({outcome}) in {run_dir / BEST_DIR}; evaluate it with\n"
            f"  python -m hzd_mjx.evaluate --checkpoint {run_dir / BEST_DIR} --out eval/{run_dir.name}")
