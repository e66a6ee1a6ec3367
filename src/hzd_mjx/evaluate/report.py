"""The evaluation's report: report.json assembled from the tasks' results (`build_report`: JSON-safe, no NaN
or infinity), the finished results read back from a report (`finished_results`, for a resumed run), atomic
file writes, and the one-line summary of a task's result printed as it finishes. `hzd_mjx.evaluate.suite`
runs the tasks, writes the report and re-exports `build_report` and `finished_results`.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from hzd_mjx.evaluate.plan import PushSearchTask, RandomizedTask, ScenarioTask, task_key


def describe_result(key: str, result: dict) -> str:
    """The one line printed as a task finishes."""
    if "error" in result:
        return f"{key}: ERROR {result['error']}"
    if "survival_rate" in result:
        walked = sum(not run["fell"] for run in result["runs"])
        median = result["tracking_error_percentiles"]
        tracking = (f", median |vx err| {median['vx_mps'][1]:.3f} m/s, |vy err| {median['vy_mps'][1]:.3f} m/s"
                    if median["vx_mps"] is not None else "")
        return f"{key}: walked on {walked} of {len(result['runs'])} randomized models{tracking}"
    if "survived_s" in result:
        error = result["tracking_error"]
        tracking = (f", |vx err| {error['vx_mps']:.3f} m/s, |vy err| {error['vy_mps']:.3f} m/s"
                    if error["vx_mps"] is not None else "")
        if error.get("yaw_rate_radps") is not None:
            tracking += f", |yaw rate err| {error['yaw_rate_radps']:.3f} rad/s"
        return f"{key}: {'FELL at' if result['fell'] else 'survived'} {result['survived_s']:.2f} s{tracking}"
    if "max_force_N" in result:
        return f"{key}: {result['max_force_N']} N ({result['status']}, {result['num_calls']} runs)"
    parts = []
    for speed, entry in result["speeds"].items():
        if "max_abs" in entry:
            check = ("" if "step_converged" not in entry else
                     ", eps check " + ("ok" if entry["step_converged"] else "NOT converged"))
            parts.append(f"{speed} m/s {entry['max_abs']:.3f} (residual {entry['residual']:.1e}{check})")
        else:
            parts.append(f"{speed} m/s: {entry.get('refused') or entry.get('error')}")
    line = f"{key}: max |multiplier| (full state, finite differences) " + "; ".join(parts)
    for speed, check in (result.get("data_driven") or {}).items():
        line += (f"; {speed} m/s from pushes: {check['max_abs']:.3f}, measured decay {check['measured_decay_per_stride']:.3f}"
                 f" a stride" if "error" not in check and check["measured_decay_per_stride"] is not None
                 else f"; {speed} m/s from pushes: {check.get('error', 'no decay measured')}")
    return line


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def build_report(results: dict[str, dict], tasks: list, header: dict) -> dict:
    """report.json (`schema.Report` after the header): header, per-scenario entries, max_push_N, Floquet
    multipliers, symmetry, the scenarios on randomized models (`randomized`, by scenario name; None without
    them); `pending` lists the tasks without a result yet (a partial report, written while the suite runs)."""
    report = dict(header)
    report["scenarios"] = {task.scenario.name: results[task.scenario.name] for task in tasks
                           if isinstance(task, ScenarioTask) and task.scenario.name in results}
    searches = {task.direction: results[task_key(task)] for task in tasks
                if isinstance(task, PushSearchTask) and task_key(task) in results}
    report["max_push_N"] = {d: r.get("max_force_N") for d, r in searches.items()} if searches else None
    report["push_search"] = searches or None
    floquet = results.get("floquet")
    report["floquet"] = floquet
    report["floquet_max_abs"] = floquet.get("max_abs") if floquet else None
    report["floquet_multipliers"] = floquet.get("multipliers") if floquet else None
    cycle = next((r for r in report["scenarios"].values() if "limit_cycle" in r), None)
    report["limit_cycle"] = cycle["limit_cycle"] if cycle else None
    report["symmetry"] = cycle["symmetry"] if cycle else None
    randomized = {task.scenario.name: results[task_key(task)] for task in tasks
                  if isinstance(task, RandomizedTask) and task_key(task) in results}
    report["randomized"] = randomized or None
    report["errors"] = {key: result["error"] for key, result in results.items() if "error" in result}
    report["pending"] = [task_key(task) for task in tasks if task_key(task) not in results]
    return _json_safe(report)


def finished_results(report: dict) -> dict[str, dict]:
    """The task results a report holds, by task key, without those that failed: what `run_suite(done=...)`
    need not run again."""
    results = {name: entry for name, entry in (report.get("scenarios") or {}).items()}
    results.update({f"push_search/{d}": entry for d, entry in (report.get("push_search") or {}).items()})
    results.update({f"randomized/{name}": entry for name, entry in (report.get("randomized") or {}).items()})
    if report.get("floquet"):
        results["floquet"] = report["floquet"]
    errors = report.get("errors") or {}
    return {key: entry for key, entry in results.items() if isinstance(entry, dict) and "error" not in entry
            and key not in errors}


def write_atomic(path: pathlib.Path, text: str) -> None:
    """Writes to a temporary file beside path, then renames it over path: a reader never sees half a file."""
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    partial.replace(path)
