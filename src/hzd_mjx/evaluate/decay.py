"""The gait's stride map measured from data: small pushes, many strides, a least-squares linear fit.

A cross-check of the full-state finite-difference Floquet analysis (`section_map.py`) that needs no
perturbed initial states (so no projection onto the closed-chain and contact constraints): the robot walks
at a constant command; a batch of simulations gets one small 0.1-s push each (random direction, magnitude
and onset), the reference simulation none. At every Poincare section (`phase` of a right-stance step, every
2 step times: the controller's steps are time-triggered) the full physical state (`section_state`) is compared
with the reference's at the same section. The deviations of stride k and k + 1 over every pushed run give
the linear stride map in the span of the deviations (dynamic mode decomposition: a truncated SVD keeps the
directions the pushes excited), whose eigenvalues are the dominant Floquet multipliers. The measured decay
of each push (`decay_factor`: the stride-by-stride ratio of the deviation's norm) is the number they must
predict.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hzd_mjx.config import Config
from hzd_mjx.evaluate.scenarios import Command, Push, Scenario
from hzd_mjx.hzd import symmetry


def section_state(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(nq + nv - 3,) the state at a section without the neutral coordinates (plane position x, y): pelvis
    height, roll, pitch, yaw (the policy observes the world yaw, so a turned gait is not the same gait),
    every other qpos; pelvis velocity in the heading frame, body angular velocity, every other qvel. SI
    units (m, rad, m/s, rad/s). `section_columns` picks the ones compared."""
    w, x, y, z = qpos[3:7]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    c, s = np.cos(yaw), np.sin(yaw)
    heading_v = [c * qvel[0] + s * qvel[1], -s * qvel[0] + c * qvel[1], qvel[2]]
    return np.concatenate([[qpos[2], roll, pitch, yaw], qpos[7:], heading_v, qvel[3:]])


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


def record_strides(theta: np.ndarray, config: Config, num_runs: int = 16, speed: float = 0.5,
                   force_range_N: tuple[float, float] = (10.0, 20.0), settle_s: float = 6.0, num_strides: int = 14,
                   seed: int = 0, model=None, num_threads: int = 0, phase: float = 0.0) -> StrideData:
    """Walks at `speed` for settle_s + num_strides strides, num_runs + 1 simulations in one numba batch: one
    unpushed, the others with one 0.1-s horizontal push each (magnitude uniform in force_range_N, direction
    uniform, onset uniform over the stride after settle_s). config: an evaluation config (`eval_config`)."""
    from hzd_mjx.evaluate import runner

    from hzd_mjx.kernel.state import R

    rng = np.random.default_rng(seed)
    stride_s = 2 * config.controller.step_time_s
    duration_s = settle_s + (num_strides + 1) * stride_s
    commands = (Command(0.0, speed, 0.0),)
    pushes = []
    for _ in range(num_runs):
        magnitude, heading = rng.uniform(*force_range_N), rng.uniform(-np.pi, np.pi)
        onset = settle_s + rng.uniform(0.0, stride_s - 0.1)
        pushes.append(Push(float(onset), 0.1, (magnitude * np.cos(heading), magnitude * np.sin(heading), 0.0)))
    chosen = [Scenario("reference", duration_s, commands)] + [
        Scenario(f"pushed_{i}", duration_s, commands, (push,)) for i, push in enumerate(pushes)]
    backend = runner.scenario_backend(config, len(chosen), model, "numba", num_threads)
    ticks = np.array([runner.scenario_ticks(s, config) for s in chosen], np.int64)
    run = backend.run_recorded(runner.repeat_theta(theta, len(chosen)), runner.scenario_episodes(chosen), ticks,
                               capacity=int(ticks.max()))
    record, nq, dt = run.recording, backend.model.nq, config.env.control_dt_s
    reference_ticks = record.ticks[0, :record.length[0]]
    t = np.arange(len(reference_ticks)) * dt
    sections = np.flatnonzero((reference_ticks[:, R.stance] == symmetry.RIGHT)
                              & (np.abs(t - reference_ticks[:, R.step_start_time_s]) < 0.5 * dt)
                              & (t >= settle_s - 1e-9))
    sections = sections + int(round(phase * config.controller.step_time_s / dt))
    sections = sections[sections < len(reference_ticks)]
    columns = section_columns(backend.model)
    states = np.full((len(chosen), len(sections), len(columns)), np.nan)
    for b in range(len(chosen)):
        for k, tick in enumerate(sections):
            if tick < record.length[b] and record.ticks[b, tick, R.alive]:
                row = record.state[b, tick]
                states[b, k] = section_state(row[:nq], row[nq:])[columns]
    yaw = int(np.flatnonzero(columns == 3)[0])  # each run's yaw within half a turn of the reference's
    states[1:, :, yaw] = states[0, :, yaw] + np.angle(np.exp(1j * (states[1:, :, yaw] - states[0, :, yaw])))
    last_push_end = max(p.t + p.duration_s for p in pushes)
    first = int(np.searchsorted(t[sections], last_push_end))
    return StrideData(states[0], states[1:], first, tuple(pushes))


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
