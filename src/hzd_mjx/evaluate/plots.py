"""PNG figures in the style of the paper's Figs. 6-10.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend), so plotting
works in worker processes and on machines without a display.
"""

from __future__ import annotations

import pathlib

import numpy as np

from hzd_mjx.evaluate import metrics
from hzd_mjx.evaluate.trajectory import Trajectory

_LEFT, _RIGHT = "tab:blue", "tab:red"
PLOT_RATE_HZ = 200.0  # time series are drawn at this rate or above (1 kHz curves look the same at 880 px)


def _figure(rows: int, cols: int, width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, cols, squeeze=False)
    return figure, axes


def _save(figure, path: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(path)
    figure.savefig(path, dpi=110)
    return path


def _shade_pushes(ax, traj: Trajectory) -> None:
    pushing = np.linalg.norm(traj.force, axis=1) > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], pushing.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2]):
        ax.axvspan(traj.t[start], traj.t[min(stop, len(traj) - 1)], color="tab:orange", alpha=0.25, lw=0)


def plot_tracking(traj: Trajectory, path: str | pathlib.Path, title: str = "") -> pathlib.Path:
    """Figs. 6-9: commanded vs actual (instantaneous and per-step) vx, vy; torso roll/pitch/yaw;
    the applied force when the run has a push (shaded in every panel)."""
    has_push = bool(np.any(traj.force != 0))
    figure, axes = _figure(4 if has_push else 3, 1, 8.0, 9.0 if has_push else 7.0)
    axes = axes[:, 0]
    steps = metrics.per_step_velocity(traj)  # from every sample; the curves are drawn at about PLOT_RATE_HZ
    full, traj = traj, traj.every(max(1, int(traj.rate_hz / PLOT_RATE_HZ))) if len(traj) > 1 else traj
    velocity = metrics.heading_velocity(traj)
    for i, label in enumerate(("$v_x$", "$v_y$")):
        ax = axes[i]
        ax.plot(traj.t, velocity[:, i], color="0.7", lw=0.6, label=f"{label} (instantaneous)")
        if len(steps.t_mid):
            ax.step(np.r_[steps.t_start, steps.t_end[-1]], np.r_[steps.v[:, i], steps.v[-1, i]], where="post",
                    color="tab:blue", lw=1.6, label=f"{label} (per-step average)")
        ax.plot(traj.t, traj.cmd[:, i], "k--", lw=1.2, label=f"{label} desired")
        ax.set_ylabel(f"{label} (m/s)")
        ax.legend(loc="upper right", fontsize=7)
    ax = axes[2]
    for i, (label, color) in enumerate(zip(("roll", "pitch", "yaw"), ("tab:red", "tab:green", "tab:purple"))):
        ax.plot(traj.t, np.degrees(traj.rpy[:, i]), color=color, lw=1.0, label=label)
    ax.set_ylabel("torso angle (deg)")
    ax.legend(loc="upper right", fontsize=7)
    if has_push:
        ax = axes[3]
        for i, label in enumerate(("$f_x$", "$f_y$", "$f_z$")):
            if np.any(traj.force[:, i] != 0):
                ax.plot(traj.t, traj.force[:, i], lw=1.2, label=label)
        ax.set_ylabel("push (N)")
        ax.legend(loc="upper right", fontsize=7)
    fell = np.asarray(full.fell, bool)
    for ax in axes:
        if has_push:
            _shade_pushes(ax, full)
        if fell.any():
            ax.axvline(full.t[np.argmax(fell)], color="k", lw=1.0)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    if title:
        figure.suptitle(title + (" (fell)" if fell.any() else ""))
    return _save(figure, path)


def plot_limit_cycles(cycles: dict, path: str | pathlib.Path, title: str = "") -> pathlib.Path:
    """Fig. 10: joint velocity against joint angle, left and right leg, from `metrics.limit_cycle`."""
    figure, axes = _figure(1, len(cycles), 4.0 * len(cycles), 3.8)
    for ax, (joint, sides) in zip(axes[0], cycles.items()):
        for side, color in (("left", _LEFT), ("right", _RIGHT)):
            q, dq = sides[side]
            ax.plot(q, dq, color=color, lw=0.8, label=side)
        ax.set_title(joint)
        ax.set_xlabel("angle (rad)")
        ax.set_ylabel("velocity (rad/s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        figure.suptitle(title)
    return _save(figure, path)


def plot_push_search(results: dict[str, dict], path: str | pathlib.Path) -> pathlib.Path:
    """The largest survived push per direction, with every probe (o survived, x fell).

    `results`: direction -> `PushSearchResult.to_json()`."""
    figure, axes = _figure(1, 1, 6.0, 3.5)
    ax = axes[0, 0]
    directions = list(results)
    for i, direction in enumerate(directions):
        result = results[direction]
        best = result["max_force_N"]
        if best is not None:
            ax.bar(i, best, color="tab:blue", alpha=0.6)
            ax.text(i, best, f"{best:.1f} N" + (" +" if result["status"] == "high_survives" else ""),
                    ha="center", va="bottom", fontsize=8)
        for force, survived in result["history"]:
            ax.plot(i + 0.3, force, "o" if survived else "x", color="tab:green" if survived else "tab:red", ms=4)
    ax.set_xticks(range(len(directions)), directions)
    ax.set_ylabel("push force, 0.1 s (N)")
    ax.set_title("largest survivable push")
    ax.grid(alpha=0.3, axis="y")
    return _save(figure, path)


def plot_survival_vs_values(values: list[dict], survived: list[bool], path: str | pathlib.Path,
                            title: str = "") -> pathlib.Path:
    """Survival (1) or fall (0) of each run against each drawn value (a model's and the run's own: one panel
    per quantity that has values), points jittered a little in height so that equal outcomes stay apart."""
    names = [name for name in values[0] if any(v[name] is not None for v in values)] if values else []
    figure, axes = _figure(1, max(1, len(names)), 2.6 * max(1, len(names)), 2.8)
    outcome = np.asarray(survived, float)
    jitter = np.random.default_rng(0).uniform(-0.06, 0.06, len(outcome))
    for ax, name in zip(axes[0], names):
        x = np.array([np.nan if v[name] is None else v[name] for v in values], float)
        ax.scatter(x, outcome + jitter, c=np.where(outcome > 0, "tab:green", "tab:red"), s=14)
        ax.set_xlabel(name)
        ax.set_yticks([0, 1], ["fell", "walked"])
        ax.set_ylim(-0.3, 1.3)
        ax.grid(alpha=0.3)
    if title:
        figure.suptitle(f"{title}: {int(outcome.sum())} of {len(outcome)} walked")
    return _save(figure, path)


def plot_multipliers(multipliers: dict[str, list], path: str | pathlib.Path) -> pathlib.Path:
    """Floquet multipliers ([[re, im], ...] per label: a speed in m/s, or None for one unlabelled set) in the
    complex plane with the unit circle."""
    figure, axes = _figure(1, 1, 4.8, 4.8)
    ax = axes[0, 0]
    angle = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(angle), np.sin(angle), "k-", lw=0.8)
    largest = 0.0
    for (label, values), marker in zip(multipliers.items(), "osd^v<>"):
        values = np.asarray(values, float).reshape(-1, 2)
        if values.size:
            largest = max(largest, float(np.hypot(values[:, 0], values[:, 1]).max()))
        ax.plot(values[:, 0], values[:, 1], marker, ms=4, fillstyle="none", label=None if label is None else f"{label} m/s")
    ax.set_aspect("equal")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title(f"Floquet multipliers, max |lambda| = {largest:.3f}")
    ax.grid(alpha=0.3)
    if any(label is not None for label in multipliers):
        ax.legend(loc="lower left", fontsize=8)
    return _save(figure, path)


def plot_training(records: list[dict], path: str | pathlib.Path, physics_dt_s: float | list[float] | None = None,
                  title: str = "", stage_starts: tuple[tuple[int, str], ...] | list = ()) -> pathlib.Path:
    """The training curve of a run: the population's mean and best episode return and its mean episode length
    per generation, against generations and cumulative samples.

    Args:
      records: the run's metrics records (`rundir.read_metrics`).
      path: the PNG to write.
      physics_dt_s: episode lengths in s with this physics step (one for all records or one per record);
        None: in steps.
      title: the figure's title.
      stage_starts: (generation, label) pairs, each drawn as a dashed line where a stage of a multi-stage
        training begins.

    Returns:
      path.
    """
    if not records:
        raise ValueError("plot_training: the run has no metrics records")
    generation = np.array([r["generation"] for r in records])
    samples = np.cumsum([r.get("samples", 0.0) for r in records]) / 1e6
    figure, axes = _figure(1, 2, 10.0, 3.6)
    ax = axes[0, 0]
    ax.plot(generation, [r["mean_return"] for r in records], color="tab:blue", label="mean return")
    ax.plot(generation, [r["max_return"] for r in records], color="tab:blue", alpha=0.4, lw=0.8, label="best member")
    ax.set_xlabel("generation")
    ax.set_ylabel("episode return")
    ax.legend(loc="lower right" if stage_starts else "upper left", fontsize=8)
    secondary = ax.secondary_xaxis("top", functions=(
        lambda g: np.interp(g, generation, samples), lambda s: np.interp(s, samples, generation)))
    secondary.set_xlabel("samples (millions)")
    ax = axes[0, 1]
    length = np.array([r["mean_length_steps"] for r in records], float)
    ax.plot(generation, length * np.asarray(physics_dt_s, float) if physics_dt_s is not None else length, color="tab:green")
    ax.set_xlabel("generation")
    ax.set_ylabel("mean episode length (s)" if physics_dt_s is not None else "mean episode length (physics steps)")
    for ax in axes[0]:
        ax.grid(alpha=0.3)
        for start, label in stage_starts:
            ax.axvline(start, color="0.4", ls="--", lw=0.8)
            ax.annotate(label, (start, 1.0), xycoords=("data", "axes fraction"), fontsize=7, rotation=90,
                        ha="right", va="top", color="0.3")
    if title:
        figure.suptitle(title)
    return _save(figure, path)
