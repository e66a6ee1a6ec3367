"""The gait's stability, two ways: the full-state Floquet map and the stride map measured from pushes.

Full-state map (`gait_floquet`): walk to a Poincare section (`SECTION_PHASE` of a right-stance step: the
controller's steps are time-triggered, so one stride is 2 step times of control ticks), chart the section
states on the constraint manifold (`section_map.SectionChart`), find the stride map's fixed point by Newton
shooting (`section_map.newton_fixed_point`) and report the eigenvalues of its Jacobian.

Data-driven check (`record_strides`, `fit_stride_map`, `decay_factor`): it needs no perturbed initial states
(so no projection onto the closed-chain and contact constraints). The robot walks at a constant command; a
batch of simulations gets one small 0.1-s push each (random direction, magnitude and onset), the reference
simulation none. At every section the full physical state (`section_state`) is compared with the
reference's at the same section. The deviations of stride k and k + 1 over every pushed run give the linear
stride map in the span of the deviations (dynamic mode decomposition: a truncated SVD keeps the directions
the pushes excited), whose eigenvalues are the dominant Floquet multipliers. The measured decay of each push
(the stride-by-stride ratio of the deviation's norm) is the number they must predict.

`analyze` runs both at each of `STRIDE_MAP_SPEEDS`: the report's "floquet" entry.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from hzd_mjx.config import Config
from hzd_mjx.evaluate import runner
from hzd_mjx.evaluate.scenarios import Command, Push, Scenario
from hzd_mjx.evaluate.schema import FloquetEntry, GaitFloquet, StrideMapCheck
from hzd_mjx.evaluate.section_map import (
    BatchedMap,
    SectionChart,
    newton_fixed_point,
    sorted_eigen,
    step_check,
)
from hzd_mjx.hzd import symmetry
from hzd_mjx.kernel import frames as kernel_frames
from hzd_mjx.kernel.state import I

RESIDUAL_TOL = 1e-2  # |P(z*) - z*| (infinity norm, chart units) above which no multipliers are reported
STEP_TOL = 0.02  # the largest |multiplier| at eps / 3 and 3 eps within this of that at eps: converged in the step
SECTION_PHASE = 0.3  # tau of the right-stance step at the section: mid single support, away from touchdowns
VELOCITY_STEP_SCALE = 10.0  # velocity coordinates' steps: eps x this (m/s, rad/s against m, rad)
STRIDE_MAP_SPEEDS = (0.0, 0.5, 1.0)  # m/s, the speeds `analyze` reports
FLOQUET_SETTLE_S = 10.0  # s walked before the full-state map's section (`FloquetSettings.settle_s`)


# ---------------------------------------------------------------------------------------------
# Sections of a walk.

def _constant_speed(speed: float, duration_s: float) -> Scenario:
    return Scenario(name="return_map", duration_s=duration_s, commands=(Command(0.0, speed, 0.0),))


def walk_to_section(theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None, speed: float = 0.5,
                    settle_s: float = 10.0, num_threads: int = 0, phase: float = 0.0):
    """Walks to the first Poincare section after settle_s, on the numba kernel.

    Args:
      theta: (P,) the policy.
      config: an evaluation config (`suite.eval_config`).
      model: the evaluation model with the PD servos; None: the project's model from config.
      speed: the constant command, m/s.
      settle_s: s walked before the section.
      num_threads: threads of the numba batch (0: all cores).
      phase: tau (0 <= phase < 1) of the right-stance step at the section (0: the tick it begins).

    Returns:
      (start, period_ticks): the KernelStart (one simulation) entering the section's tick (its state after
      the tick before, the controller's memory with it), and one stride (two step times) in control ticks.

    Raises:
      RuntimeError: the robot falls before the section.
    """
    dt = config.env.control_dt_s
    if not 0.0 <= phase < 1.0:
        raise ValueError(f"walk_to_section: phase must be in [0, 1), got {phase}")
    scenario = _constant_speed(speed, settle_s + 2.0 + config.controller.step_time_s)
    recording = runner.record_scenarios([scenario], theta, config, model, num_threads)[0]
    sections = runner.step_begins(recording, dt, symmetry.RIGHT, settle_s)
    sections = sections[np.asarray(recording.alive)[sections] != 0]
    if not sections.size:
        raise RuntimeError(f"return map: the robot fell before a right-stance section after {settle_s} s at {speed} m/s")
    section = int(sections[0]) + int(round(phase * config.controller.step_time_s / dt))
    if section >= len(recording.t) or not recording.alive[section]:
        raise RuntimeError(f"return map: the robot fell before the section after {settle_s} s at {speed} m/s")
    backend = runner.scenario_backend(config, 1, model, "numba", num_threads)
    start = backend.run_recorded(runner.repeat_theta(theta, 1), runner.scenario_episodes([scenario]), section).end
    return start, int(round(2 * config.controller.step_time_s / dt))


def run_from(theta: np.ndarray, config: Config, model: mujoco.MjModel | None, speed: float, start,
             num_ticks: int, num_threads: int = 0):
    """Continues every simulation of a start at a constant command, as one numba batch.

    Args:
      theta: (P,) the policy.
      config: an evaluation config.
      model: the evaluation model (None: the project's).
      speed: the command, m/s.
      start: a KernelStart of m simulations (`walk_to_section`, or its rows with perturbed states).
      num_ticks: control ticks to run.
      num_threads: threads of the batch (0: all cores).

    Returns:
      The KernelRun (no recording).
    """
    count = len(start.qpos)
    episodes = runner.scenario_episodes([_constant_speed(speed, 1.0)] * count)
    return runner.scenario_backend(config, count, model, "numba", num_threads).run_recorded(
        runner.repeat_theta(theta, count), episodes, num_ticks, start=start)


# ---------------------------------------------------------------------------------------------
# The full-state map.

@dataclasses.dataclass(frozen=True)
class FloquetSettings:
    """How `gait_floquet` takes the map."""

    eps: float = 2e-3  # finite-difference step: m, rad and memory units; velocities x VELOCITY_STEP_SCALE
    settle_s: float = FLOQUET_SETTLE_S  # s walked before the first section
    phase: float = SECTION_PHASE  # tau of the right-stance step at the section
    tol: float = RESIDUAL_TOL  # fixed-point residual (chart units) below which multipliers are reported
    step_tol: float = STEP_TOL  # the step check's tolerance on the largest |multiplier|
    check_steps: bool = True  # also take the map at eps / 3 and 3 eps (`section_map.step_check`)
    settle_strides: int = 40  # strides walked at most after settle_s until a stride moves the state by <= tol


def dof_labels(model: mujoco.MjModel) -> list[str]:
    """(nv,) a name per degree of freedom: the free joint's as base_x, _y, _z, _rx, _ry, _rz (body frame)."""
    labels = []
    for dof in range(model.nv):
        joint = int(model.dof_jntid[dof])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint) or f"joint{joint}"
        if model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE:
            name = f"base_{('x', 'y', 'z', 'rx', 'ry', 'rz')[dof - model.jnt_dofadr[joint]]}"
        labels.append(name)
    return labels


def describe_mode(chart: SectionChart, vector: np.ndarray, count: int = 5) -> list[dict]:
    """The `count` largest components of a chart vector (an eigenvector), in the model's own coordinates:
    'q:<dof>' configuration, 'v:<dof>' velocity, 'memory:<field>[i]', each with its share of the norm."""
    kq, kv, _ = chart.sizes
    vector = np.asarray(vector)
    parts = np.concatenate([np.abs(chart.position_basis @ vector[:kq]), np.abs(chart.velocity_basis @ vector[kq:kq + kv]),
                            np.abs(vector[kq + kv:])])
    dofs = dof_labels(chart.model)
    names = [f"q:{d}" for d in dofs] + [f"v:{d}" for d in dofs] + [f"memory:{n}" for n in chart.labels()[kq + kv:]]
    total = float(np.linalg.norm(parts)) or 1.0
    order = np.argsort(-parts, kind="stable")[:count]
    return [{"coordinate": names[i], "share": round(float(parts[i] / total), 4)} for i in order]


def chart_map(theta: np.ndarray, config, model: mujoco.MjModel, speed: float, chart: SectionChart, start,
              period_ticks: int, num_threads: int = 0) -> BatchedMap:
    """The stride map in a chart's coordinates.

    Args:
      theta, config, model, speed, num_threads: as `run_from`.
      chart: the section chart at the section state.
      start: the KernelStart at the section (one simulation).
      period_ticks: one stride in control ticks.

    Returns:
      A batched map (m, k) -> (m, k): one numba batch of m simulations, each one stride from its section
      state; it raises RuntimeError if a perturbed stride falls.
    """
    def return_map(points: np.ndarray) -> np.ndarray:
        states = [chart.state(z) for z in np.atleast_2d(points)]
        rows = start.rows(np.zeros(len(states), int))
        rows = dataclasses.replace(rows, qpos=np.stack([s[0] for s in states]), qvel=np.stack([s[1] for s in states]),
                                   fs=np.stack([s[2] for s in states]))
        run = run_from(theta, config, model, speed, rows, period_ticks, num_threads)
        if not np.all(run.end.ist[:, I.alive] != 0) or np.any(run.result.diverged):
            raise RuntimeError(f"return map: a perturbed stride fell at {speed} m/s")
        return np.stack([chart.coordinates(q, v, f) for q, v, f in zip(run.end.qpos, run.end.qvel, run.end.fs)])

    return return_map


def settle_on_cycle(theta: np.ndarray, config, model: mujoco.MjModel, speed: float, settings: FloquetSettings,
                    num_threads: int = 0):
    """Walks to a section (`walk_to_section`), then on stride by stride (at most settings.settle_strides) until a
    stride moves the state by at most settings.tol: a slowly settling gait (a multiplier near 1) is still far
    from its cycle after settle_s.

    Args:
      theta, config, model, speed, num_threads: as `run_from`.
      settings: the section (settle_s, phase) and the tolerances.

    Returns:
      (start, period_ticks, the chart at start, strides walked after settle_s).
    """
    start, period_ticks = walk_to_section(theta, config, model, speed, settings.settle_s, num_threads, settings.phase)
    for settled in range(settings.settle_strides + 1):
        chart = SectionChart(model, start.qpos[0], start.qvel[0], start.fs[0])
        if settled == settings.settle_strides:
            break
        after = run_from(theta, config, model, speed, start, period_ticks, num_threads).end
        if np.max(np.abs(chart.coordinates(after.qpos[0], after.qvel[0], after.fs[0]))) <= settings.tol:
            break
        start = after
    return start, period_ticks, chart, settled


def gait_floquet(theta: np.ndarray, config, model: mujoco.MjModel | None = None, speed: float = 0.5,
                 settings: FloquetSettings = FloquetSettings(), num_threads: int = 0) -> GaitFloquet:
    """Floquet multipliers of the full-state stride map at `speed` m/s.

    Settles on the cycle (`settle_on_cycle`), builds the chart there, finds the fixed point by Newton shooting
    (steps eps for positions and memory, eps x VELOCITY_STEP_SCALE for velocities), and (check_steps) checks
    the multipliers at eps / 3 and 3 eps (`section_map.step_check`).

    Args:
      theta: (P,) the policy.
      config: an evaluation config (`suite.eval_config`).
      model: the evaluation model with the PD servos; None: the project's model from config.
      speed: the constant command, m/s.
      settings: the map's step, section and tolerances.
      num_threads: threads of the numba batches (0: all cores).

    Returns:
      A JSON-ready dict: speed, eps, dimension (kq, kv, km), num_contacts, settle_strides, residual,
      residual_history, residual_tol, converged; with a converged fixed point also multipliers ([[re, im], ...]
      by decreasing magnitude), max_abs, stable, step_check, step_converged, step_tol, constant_memory and the
      dominant mode's largest components (`describe_mode`); otherwise `refused` saying why.
    """
    if model is None:
        from hzd_mjx.backends import common

        model = common.make_training_model(config)
    start, period_ticks, chart, settled = settle_on_cycle(theta, config, model, speed, settings, num_threads)
    kq, kv, km = chart.sizes
    eps, tol = settings.eps, settings.tol
    steps = np.concatenate([np.full(kq, eps), np.full(kv, eps * VELOCITY_STEP_SCALE), np.full(km, eps)])
    return_map = chart_map(theta, config, model, speed, chart, start, period_ticks, num_threads)
    shot = newton_fixed_point(return_map, np.zeros(chart.dimension), steps, tol)
    out = {"speed": speed, "eps": eps, "dimension": [kq, kv, km], "num_contacts": len(chart.contacts),
           "settle_strides": settled, "residual": shot.residual, "residual_history": list(shot.history),
           "residual_tol": tol, "converged": shot.converged}
    if not shot.converged:
        out["refused"] = f"no fixed point: residual {shot.residual:.3g} > {tol:g} after Newton shooting"
        return out
    out.update(_multipliers(chart, shot, return_map, steps, settings))
    return out


def _multipliers(chart: SectionChart, shot, return_map: BatchedMap, steps: np.ndarray,
                 settings: FloquetSettings) -> dict:
    """gait_floquet's entries of a converged fixed point. Memory the controller never changes on this gait (a
    row of DP that is the unit row: e.g. the carried posture of joints no offset or leak acts on) is a constant
    of the controller, not state: each such coordinate is an exact multiplier 1 of a block-triangular DP. They
    are named and left out."""
    kq, kv, _ = chart.sizes
    k = chart.dimension
    constant = [i for i in range(kq + kv, k) if np.max(np.abs(shot.jacobian[i] - np.eye(k)[i])) < 1e-9]
    keep = np.array([i for i in range(k) if i not in constant])
    values, vectors = sorted_eigen(shot.jacobian[np.ix_(keep, keep)])
    full_vectors = np.zeros((k, len(keep)), complex)
    full_vectors[keep] = vectors
    out = {"multipliers": [[float(v.real), float(v.imag)] for v in values], "max_abs": float(np.abs(values[0])),
           "stable": bool(np.abs(values[0]) < 1.0)}
    if settings.check_steps:
        check = step_check(return_map, shot.z, steps, shot.jacobian, keep=keep)
        out.update(step_check=check, step_converged=bool(check["max_abs_spread"] <= settings.step_tol),
                   step_tol=settings.step_tol)
    out.update(constant_memory=[chart.labels()[i] for i in constant],
               dominant_mode=describe_mode(chart, full_vectors[:, 0]))
    return out


# ---------------------------------------------------------------------------------------------
# The stride map measured from pushes.

def section_state(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(nq + nv - 3,) the state at a section without the neutral coordinates (plane position x, y): pelvis
    height, roll, pitch, yaw (the policy observes the world yaw, so a turned gait is not the same gait),
    every other qpos; pelvis velocity in the heading frame, body angular velocity, every other qvel. SI
    units (m, rad, m/s, rad/s). `section_columns` picks the ones compared."""
    rpy, heading_v = np.zeros(3), np.zeros(2)
    kernel_frames.quat_to_rpy(np.ascontiguousarray(qpos[3:7], np.float64), rpy)
    kernel_frames.heading_velocity(np.ascontiguousarray(qvel[:3], np.float64), rpy[2], heading_v)
    return np.concatenate([[qpos[2]], rpy, qpos[7:], heading_v, [qvel[2]], qvel[3:]])


def section_columns(model) -> np.ndarray:
    """Indices into `section_state` of the coordinates the stride map is fitted on: all but those of ball
    joints (Cassie's Achilles rods: their spin about their own axis is neutral, a multiplier just below 1
    that no push excites on purpose, and the rest of their orientation is fixed by the closed chain)."""
    import mujoco

    drop = []
    for joint in np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_BALL):
        q, v = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
        drop += [4 + (i - 7) for i in range(q, q + 4)] + [4 + (model.nq - 7) + dof for dof in range(v, v + 3)]
    return np.setdiff1d(np.arange(model.nq + model.nv - 3), drop)


@dataclasses.dataclass(frozen=True)
class StrideData:
    """Section states of a reference run and of pushed runs, stride by stride from the first push on."""

    reference: np.ndarray  # (K, n) the unpushed run (`section_state`'s `section_columns`)
    pushed: np.ndarray  # (S, K, n) each pushed run (NaN from a fall on)
    first_stride: int  # index (in K) of the first section after every push has ended
    pushes: tuple[Push, ...]  # (S,) the push of each run


@dataclasses.dataclass(frozen=True)
class StrideExperiment:
    """The pushes of `record_strides`: num_runs pushed runs beside one unpushed, each with one 0.1-s horizontal
    push (magnitude uniform in force_range_N, direction uniform, onset uniform over the stride after settle_s)."""

    num_runs: int = 16
    speed: float = 0.5  # m/s, the constant command
    force_range_N: tuple[float, float] = (10.0, 20.0)
    settle_s: float = 6.0  # s walked before the pushes
    num_strides: int = 14  # strides recorded after settle_s
    seed: int = 0  # of the pushes
    phase: float = 0.0  # tau of the right-stance step at the section


def _pushed_scenarios(experiment: StrideExperiment, stride_s: float) -> list[Scenario]:
    rng = np.random.default_rng(experiment.seed)
    duration_s = experiment.settle_s + (experiment.num_strides + 1) * stride_s
    commands = (Command(0.0, experiment.speed, 0.0),)
    pushes = []
    for _ in range(experiment.num_runs):
        magnitude, heading = rng.uniform(*experiment.force_range_N), rng.uniform(-np.pi, np.pi)
        onset = experiment.settle_s + rng.uniform(0.0, stride_s - 0.1)
        pushes.append(Push(float(onset), 0.1, (magnitude * np.cos(heading), magnitude * np.sin(heading), 0.0)))
    return [Scenario("reference", duration_s, commands)] + [
        Scenario(f"pushed_{i}", duration_s, commands, (push,)) for i, push in enumerate(pushes)]


def record_strides(theta: np.ndarray, config: Config, experiment: StrideExperiment = StrideExperiment(),
                   model=None, num_threads: int = 0) -> StrideData:
    """Records the section states of an unpushed run and of pushed ones, num_runs + 1 simulations in one numba
    batch (`runner.record_scenarios`).

    Args:
      theta: (P,) the policy.
      config: an evaluation config (`suite.eval_config`).
      experiment: the speed, the pushes and the strides recorded.
      model: the evaluation model (None: the project's).
      num_threads: threads of the batch (0: all cores).

    Returns:
      The StrideData of the runs.
    """
    stride_s, dt = 2 * config.controller.step_time_s, config.env.control_dt_s
    chosen = _pushed_scenarios(experiment, stride_s)
    recordings = runner.record_scenarios(chosen, theta, config, model, num_threads)
    reference = recordings[0]
    sections = runner.step_begins(reference, dt, symmetry.RIGHT, experiment.settle_s)
    sections = sections + int(round(experiment.phase * config.controller.step_time_s / dt))
    sections = sections[sections < len(reference.t)]
    nominal = model if model is not None else runner.scenario_backend(config, len(chosen), None, "numba", num_threads).model
    columns = section_columns(nominal)
    states = np.full((len(chosen), len(sections), len(columns)), np.nan)
    for b, recording in enumerate(recordings):
        for k, tick in enumerate(sections):
            if tick < len(recording.t) and recording.alive[tick]:
                states[b, k] = section_state(recording.qpos[tick], recording.qvel[tick])[columns]
    yaw = int(np.flatnonzero(columns == 3)[0])  # each run's yaw within half a turn of the reference's
    states[1:, :, yaw] = states[0, :, yaw] + np.angle(np.exp(1j * (states[1:, :, yaw] - states[0, :, yaw])))
    pushes = tuple(s.pushes[0] for s in chosen[1:])
    first = int(np.searchsorted(reference.t[sections], max(p.t + p.duration_s for p in pushes)))
    return StrideData(states[0], states[1:], first, pushes)


def fit_stride_map(data: StrideData, energy: float = 0.999, max_rank: int = 12) -> dict:
    """The linear stride map of the deviations from the reference, by least squares in their leading
    directions (truncated SVD, rank <= max_rank, `energy` of the variance kept, coordinates scaled by their
    spread). Returns {'multipliers': [[re, im], ...] by decreasing magnitude, 'max_abs', 'rank',
    'num_pairs', 'fit_residual' (relative)}."""
    deviations = data.pushed[:, data.first_stride:] - data.reference[None, data.first_stride:]
    before, after = deviations[:, :-1].reshape(-1, deviations.shape[-1]), deviations[:, 1:].reshape(-1, deviations.shape[-1])
    keep = np.all(np.isfinite(before), axis=1) & np.all(np.isfinite(after), axis=1)
    before, after = before[keep], after[keep]
    if len(before) < 3:
        raise RuntimeError(f"stride map: only {len(before)} stride pairs (did the pushed runs fall?)")
    scale = np.maximum(before.std(axis=0), 1e-12)
    X, Y = (before / scale).T, (after / scale).T  # (n, M)
    u, sigma, vt = np.linalg.svd(X, full_matrices=False)
    cumulative = np.cumsum(sigma ** 2) / np.sum(sigma ** 2)
    rank = int(min(max_rank, np.searchsorted(cumulative, energy) + 1, len(sigma)))
    u, sigma, vt = u[:, :rank], sigma[:rank], vt[:rank]
    reduced = u.T @ Y @ vt.T @ np.diag(1.0 / sigma)
    values = np.linalg.eigvals(reduced)
    order = np.argsort(-np.abs(values), kind="stable")
    residual = np.linalg.norm(Y - u @ reduced @ (u.T @ X)) / max(np.linalg.norm(Y), 1e-300)
    return {"multipliers": [[float(v.real), float(v.imag)] for v in values[order]],
            "max_abs": float(np.abs(values).max()), "rank": rank, "num_pairs": int(len(before)),
            "fit_residual": float(residual)}


def decay_factor(data: StrideData) -> dict:
    """The measured decay: per pushed run, the norm of its deviation from the reference at each section
    (coordinates scaled by their spread over the runs at the first section after the pushes), and the
    geometric-mean ratio from one stride to the next over the strides that follow. Returns
    {'factor_per_stride' (median over the runs), 'factors' per run, 'norms' (S, K')}."""
    deviations = data.pushed[:, data.first_stride:] - data.reference[None, data.first_stride:]
    scale = np.maximum(np.nanstd(deviations[:, 0], axis=0), 1e-12)
    norms = np.linalg.norm(deviations / scale, axis=2)
    factors = []
    for row in norms:
        row = row[np.isfinite(row) & (row > 0)]
        if len(row) >= 3:
            factors.append(float(np.exp(np.polyfit(np.arange(len(row)), np.log(row), 1)[0])))
    return {"factor_per_stride": float(np.median(factors)) if factors else None, "factors": factors,
            "norms": norms.tolist()}


# ---------------------------------------------------------------------------------------------
# Both, at each speed.

def _error(error: Exception) -> str:
    return f"{error.__class__.__name__}: {' '.join(str(error).split())}"


def stride_map_check(theta: np.ndarray, config: Config, model=None, settle_s: dict[str, float] | None = None,
                     num_threads: int = 0) -> dict[str, StrideMapCheck]:
    """The data-driven check at each of STRIDE_MAP_SPEEDS: 16 small pushes (10-20 N, 0.1 s) in one numba batch,
    the least-squares stride map's dominant multipliers and the measured stride-by-stride decay of the
    pushes' deviation.

    Args:
      theta, config, model, num_threads: as `record_strides`.
      settle_s: by f"{speed:g}", when the pushes begin (s; default 6): where the gait has settled onto its
        cycle (a fit while it still settles is not the cycle's map), e.g. as long as the full-state map walked.

    Returns:
      By f"{speed:g}": `fit_stride_map`'s entries with measured_decay_per_stride and num_fell, or
      {'error': one line} where the gait falls.
    """
    checks = {}
    for speed in STRIDE_MAP_SPEEDS:
        try:
            experiment = StrideExperiment(speed=speed, settle_s=(settle_s or {}).get(f"{speed:g}", 6.0))
            data = record_strides(theta, config, experiment, model, num_threads)
            fit, measured = fit_stride_map(data), decay_factor(data)
            checks[f"{speed:g}"] = dict(fit, measured_decay_per_stride=measured["factor_per_stride"],
                                        num_fell=int(np.isnan(data.pushed[:, -1, 0]).sum()))
        except Exception as error:  # noqa: BLE001 -- a gait that falls has no stride map; say why, keep the rest
            checks[f"{speed:g}"] = {"error": _error(error)}
    return checks


def analyze(theta: np.ndarray, config: Config, model=None, speed: float = 0.5, eps: float = 2e-3,
            num_threads: int = 0) -> FloquetEntry:
    """The report's "floquet" entry: the full-state map (`gait_floquet`) at each of STRIDE_MAP_SPEEDS and
    `speed`, with the step check at `speed` only, and the data-driven check beside it (`stride_map_check`,
    its pushes once the gait has walked as long as the map did).

    Args:
      theta, config, model, num_threads: as `gait_floquet`.
      speed: m/s, the speed of the step check and of the headline entries.
      eps: the finite-difference step (`FloquetSettings.eps`).

    Returns:
      {'method': 'full_state', 'speed', 'eps', 'speeds' (by f"{speed:g}": gait_floquet's dict or
      {'speed', 'error'}), 'max_abs', 'stable', 'multipliers', 'residual' (those of `speed`),
      'data_driven'}: a `schema.FloquetEntry`.
    """
    speeds = {}
    for each in sorted(set(STRIDE_MAP_SPEEDS) | {speed}):
        settings = FloquetSettings(eps=eps, check_steps=each == speed)
        try:
            speeds[f"{each:g}"] = gait_floquet(theta, config, model, each, settings, num_threads)
        except Exception as error:  # noqa: BLE001 -- a gait that falls has no stride map; say why, keep the rest
            speeds[f"{each:g}"] = {"speed": each, "error": _error(error)}
    main = speeds[f"{speed:g}"]
    stride_s = 2 * config.controller.step_time_s
    settle_s = {key: FLOQUET_SETTLE_S + entry.get("settle_strides", 0) * stride_s for key, entry in speeds.items()}
    return {"method": "full_state", "speed": speed, "eps": eps, "speeds": speeds,
            "max_abs": main.get("max_abs"), "stable": main.get("stable"),
            "multipliers": main.get("multipliers"), "residual": main.get("residual"),
            "data_driven": stride_map_check(theta, config, model, settle_s, num_threads)}
