"""Native-MuJoCo simulation of scenarios at the paper's rates: their recordings and trajectories.

Two ticks run the controller (`TICKS`): "numba", the kernel that trains (`backends.native_loops`, the
default), runs a whole batch of scenarios in one compiled call, one simulation per scenario, each with its
own duration, commands and pushes, and records every control tick into preallocated arrays; "jax", the
reference (`task.core.Task.tick`), runs the batch vmapped with a Python recorder. Physics and PD run at the
config's physics step, the controller at its control step (`suite.eval_config` sets 0.5 ms / 1 ms and the
full collision model). `record_scenarios` gives each run's `Recording` (every control tick, the full state);
`simulate_batch` the `Trajectory` made of it; `survives_batch` only whether each run walked to its end.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.backends import common
from hzd_mjx.kernel.state import I, R
from hzd_mjx.backends.native import NativeBackend
from hzd_mjx.backends.native_reference import ReferenceBackend
from hzd_mjx.config import Config
from hzd_mjx.evaluate.scenarios import Scenario
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.hzd import frames
from hzd_mjx.task import core, episode as episode_lib

Tick = Literal["numba", "jax"]
TICKS: tuple[str, ...] = ("numba", "jax")


@functools.lru_cache(maxsize=8)
def scenario_backend(config: Config, num_envs: int, model: mujoco.MjModel | None, tick: str = "jax",
             num_threads: int = 0) -> NativeBackend:
    """One backend (and its compiled tick) per config, batch size, model and tick, reused across runs.

    Args:
      config: an evaluation config.
      num_envs: the batch size.
      model: the model with the PD servos; None: the project's model from config.
      tick: "numba" (`NativeBackend`) or "jax" (the reference backend).
      num_threads: numba tick: threads (0: all cores).

    Returns:
      The backend.
    """
    model = model if model is not None else common.make_training_model(config)
    kind = NativeBackend if tick == "numba" else ReferenceBackend  # "jax": the JAX tick, the reference
    return kind(config, num_envs, num_threads, model=model)


def scenario_episode(scenario: Scenario) -> episode_lib.Episode:
    commands = np.array([[c.t, c.vx, c.vy, c.yaw_rate] for c in scenario.commands], np.float32)
    pushes = np.array([[p.t, p.duration_s, *p.force_N] for p in scenario.pushes], np.float32).reshape(-1, 5)
    return episode_lib.from_schedules(commands, pushes)


def scenario_episodes(scenarios: Sequence[Scenario]) -> episode_lib.Episode:
    """One batched Episode (N rows) of N scenarios. Shorter schedules are padded with rows that never act:
    commands that start at +inf, pushes of zero force and duration at +inf."""
    episodes = [scenario_episode(s) for s in scenarios]
    num_commands = max(e.command_t_s.shape[0] for e in episodes)
    num_pushes = max(e.push_t_s.shape[0] for e in episodes)

    def pad(e: episode_lib.Episode) -> episode_lib.Episode:
        c, k = num_commands - e.command_t_s.shape[0], num_pushes - e.push_t_s.shape[0]
        return e.replace(command_t_s=jnp.concatenate([e.command_t_s, jnp.full(c, jnp.inf)]),
                         command=jnp.concatenate([e.command, jnp.repeat(e.command[-1:], c, axis=0)]),
                         push_t_s=jnp.concatenate([e.push_t_s, jnp.full(k, jnp.inf)]),
                         push_duration_s=jnp.concatenate([e.push_duration_s, jnp.zeros(k)]),
                         push_force_N=jnp.concatenate([e.push_force_N, jnp.zeros((k, 3))]))

    return jax.tree.map(lambda *rows: jnp.stack(rows), *[pad(e) for e in episodes])


def with_values(episodes: episode_lib.Episode, values: Sequence[dict]) -> episode_lib.Episode:
    """The batched episodes with row b's scalar fields set from values[b] ({field name: value}; each dict has the
    same names)."""
    if len(values) != episodes.latency_steps.shape[0]:
        raise ValueError(f"simulate: {len(values)} episode values for {episodes.latency_steps.shape[0]} simulations")
    names = values[0].keys() if values else ()
    return episodes.replace(**{name: jnp.asarray([v[name] for v in values], getattr(episodes, name).dtype)
                               for name in names})


def scenario_ticks(scenario: Scenario, config: Config) -> int:
    """The scenario's duration in control ticks."""
    return int(round(scenario.duration_s / config.env.control_dt_s))


def repeat_theta(theta: np.ndarray, count: int) -> np.ndarray:
    """(count, P) float32: theta (P,) repeated, or theta (count, P) as it is."""
    theta = np.asarray(theta, np.float32)
    return np.ascontiguousarray(np.broadcast_to(theta, (count, theta.shape[-1])))


@dataclasses.dataclass(frozen=True)
class Recording:
    """One simulation's control ticks, T rows, up to and with the tick of its fall."""

    t: np.ndarray  # (T,) s
    qpos: np.ndarray  # (T, nq) the state after the tick
    qvel: np.ndarray  # (T, nv)
    alive: np.ndarray  # (T,) nonzero while the robot stands
    stance: np.ndarray  # (T,) the controller's stance side, symmetry.LEFT or RIGHT
    step_start_s: np.ndarray  # (T,) the controller's step start time, s
    cmd: np.ndarray  # (T, 3) commanded vx, vy, m/s (heading frame), yaw rate, rad/s
    force: np.ndarray  # (T, 3) applied pelvis force, N


def step_begins(recording: Recording, control_dt_s: float, stance: int, after_s: float = 0.0) -> np.ndarray:
    """Indices of the ticks at or after after_s (s) at which a step of `stance` (symmetry.LEFT/RIGHT) begins:
    the controller's step start time is that tick's (within half a control tick of control_dt_s)."""
    dt = control_dt_s
    return np.flatnonzero((recording.t >= after_s - 1e-9) & (recording.stance == stance)
                          & (np.abs(recording.t - recording.step_start_s) < 0.5 * dt))


def make_trajectory(layout, config: Config, recording: Recording, record_qpos: bool = False) -> Trajectory:
    """The `Trajectory` of a recording (layout: `robot.names.make_layout` of the model that ran). The force
    reads 0 from the fall on; qpos is kept with record_qpos (for video)."""
    t, qpos, qvel = recording.t, recording.qpos, recording.qvel
    count = len(t)
    fell = np.maximum.accumulate(np.logical_not(np.asarray(recording.alive, bool))) if count else np.zeros(0, bool)
    rpy = np.asarray(jax.vmap(frames.quat_to_rpy)(jnp.asarray(qpos[:, 3:7]))) if count else np.zeros((0, 3))
    phase = np.clip((t - recording.step_start_s) / config.controller.step_time_s, 0.0, 1.0 - 1e-9)
    return Trajectory(
        t=t, cmd=np.asarray(recording.cmd, float).reshape(count, 3), pelvis_pos=qpos[:, 0:3], pelvis_vel=qvel[:, 0:3],
        rpy=rpy, force=np.where(fell[:, None], 0.0, np.asarray(recording.force, float).reshape(count, 3)), fell=fell,
        joint_q=qpos[:, layout.joint_qpos], joint_dq=qvel[:, layout.joint_qvel],
        stance=np.asarray(recording.stance).astype(int), phase=phase,
        qpos=qpos if record_qpos else None,
    )


class _Recorder:
    """Collects one simulation's samples at every control tick of the JAX tick's loop."""

    def __init__(self, backend: NativeBackend, episode: episode_lib.Episode, sim: int):
        self.backend, self.episode, self.sim = backend, episode, sim
        self.rows: dict[str, list] = {k: [] for k in ("t", "qpos", "qvel", "alive", "stance", "step_start")}

    def __call__(self, tick: int, time_s: float, batch, carry: core.Carry) -> None:
        controller = carry.controller
        rows = self.rows
        rows["t"].append(time_s)
        rows["qpos"].append(batch.bind("qpos")[self.sim].copy())
        rows["qvel"].append(batch.bind("qvel")[self.sim].copy())
        rows["alive"].append(bool(carry.alive[self.sim]))
        rows["stance"].append(int(controller.stance[self.sim]))
        rows["step_start"].append(float(controller.step_start_time_s[self.sim]))  # float32 start time

    def recording(self, num_ticks: int | None = None) -> Recording:
        """The samples of the first num_ticks ticks (None: all), up to and with the tick of the fall."""
        alive = np.array(self.rows["alive"], bool)[:num_ticks]
        count = int(np.argmin(alive)) + 1 if not alive.all() else len(alive)
        nq, nv = self.backend.model.nq, self.backend.model.nv
        t = np.array(self.rows["t"][:count], float)
        times = jnp.asarray(t, jnp.float32)
        return Recording(
            t=t, qpos=np.array(self.rows["qpos"][:count]).reshape(count, nq),
            qvel=np.array(self.rows["qvel"][:count]).reshape(count, nv), alive=alive[:count],
            stance=np.array(self.rows["stance"][:count]), step_start_s=np.array(self.rows["step_start"][:count]),
            cmd=np.asarray(jax.vmap(lambda s: episode_lib.command_at(self.episode, s))(times)),
            force=np.asarray(jax.vmap(lambda s: episode_lib.push_force_at(self.episode, s))(times)))


def _record_jax(backend: NativeBackend, thetas: np.ndarray, episodes: episode_lib.Episode,
                ticks: np.ndarray) -> list[Recording]:
    recorders = [_Recorder(backend, jax.tree.map(lambda x: x[b], episodes), b) for b in range(len(ticks))]
    backend.rollout(thetas, episodes, int(ticks.max()), recorder=lambda *args: [r(*args) for r in recorders])
    return [r.recording(int(n)) for r, n in zip(recorders, ticks)]


def _record_numba(backend: NativeBackend, thetas: np.ndarray, episodes: episode_lib.Episode, ticks: np.ndarray,
                  models: Sequence[mujoco.MjModel] | None) -> list[Recording]:
    if models is not None:
        backend.use_models(list(models))
    try:
        run = backend.run_recorded(thetas, episodes, ticks, capacity=int(ticks.max()))
    finally:  # the backend is cached and shared: the next run steps the nominal model again
        if models is not None:
            backend.use_models(None)
    record, nq, dt = run.recording, backend.model.nq, backend.config.env.control_dt_s
    recordings = []
    for b in range(len(ticks)):
        rows = slice(0, int(record.length[b]))
        state, ticks_b = record.state[b, rows], record.ticks[b, rows]
        recordings.append(Recording(
            t=np.arange(len(state)) * dt, qpos=state[:, :nq].copy(), qvel=state[:, nq:].copy(),
            alive=ticks_b[:, R.alive], stance=ticks_b[:, R.stance], step_start_s=ticks_b[:, R.step_start_time_s],
            cmd=ticks_b[:, R.command:R.command + 3], force=ticks_b[:, R.force:R.force + 3]))
    return recordings


def record_scenarios(scenarios: Sequence[Scenario], theta: np.ndarray, config: Config,
                     model: mujoco.MjModel | None = None, num_threads: int = 0, tick: Tick = "numba",
                     models: Sequence[mujoco.MjModel] | None = None,
                     episode_values: Sequence[dict] | None = None) -> list[Recording]:
    """Runs the scenarios as one batch, one simulation each (its own duration, commands and pushes), and returns
    each one's `Recording` (every control tick, to its end or its fall).

    Args:
      scenarios: N scenarios.
      theta: (P,) the policy for all, or (N, P) one each.
      config: an evaluation config (`suite.eval_config`).
      model: a Cassie model with the PD servos (`robot.cassie.add_pd_actuators`), e.g. from another MJCF; None
        builds the project's model from config.env (variant and timestep).
      num_threads: numba tick: threads of the batch (0: all cores).
      tick: "numba", the kernel's compiled rollout; "jax", the reference tick, vmapped over the batch (every
        simulation runs until the longest ends or all have fallen; each recording is then cut to its own).
      models: numba tick only, the model each simulation steps with (e.g. `robot.randomize` copies of model: the
        same sizes); None: model for all.
      episode_values: numba tick only, per simulation the `episode_lib.Episode` fields to set (`with_values`:
        latency_steps, obs_noise_scale, noise_seed); None: the scenarios' own (no latency or noise).

    Returns:
      N recordings, in the order of scenarios.
    """
    scenarios = list(scenarios)
    if tick not in TICKS:
        raise ValueError(f"simulate: tick must be one of {TICKS}, got {tick!r}")
    if tick == "jax" and (models is not None or episode_values is not None):
        raise ValueError("simulate: models and episode_values (one per simulation) need the numba tick")
    backend = scenario_backend(config, len(scenarios), model, tick, num_threads)
    ticks = np.array([scenario_ticks(s, config) for s in scenarios], np.int64)
    thetas, episodes = repeat_theta(theta, len(scenarios)), scenario_episodes(scenarios)
    if episode_values is not None:
        episodes = with_values(episodes, episode_values)
    if tick == "jax":
        return _record_jax(backend, thetas, episodes, ticks)
    return _record_numba(backend, thetas, episodes, ticks, models)


def simulate_batch(scenarios: Sequence[Scenario], theta: np.ndarray, config: Config,
                   model: mujoco.MjModel | None = None, record_qpos: bool = False, num_threads: int = 0,
                   tick: Tick = "numba", models: Sequence[mujoco.MjModel] | None = None,
                   episode_values: Sequence[dict] | None = None) -> list[Trajectory]:
    """The `Trajectory` of each scenario's run, each to its end or its fall.

    Args:
      scenarios, theta, config, model, num_threads, tick, models, episode_values: as `record_scenarios`.
      record_qpos: keep every tick's qpos in the trajectory (for video).

    Returns:
      N trajectories, in the order of scenarios.
    """
    scenarios = list(scenarios)
    recordings = record_scenarios(scenarios, theta, config, model, num_threads, tick, models, episode_values)
    layout = scenario_backend(config, len(scenarios), model, tick, num_threads).index.layout
    return [make_trajectory(layout, config, recording, record_qpos) for recording in recordings]


def survives_batch(scenarios: Sequence[Scenario], theta: np.ndarray, config: Config,
                   model: mujoco.MjModel | None = None, num_threads: int = 0, tick: Tick = "numba") -> np.ndarray:
    """Which of the scenarios the robot walks to the end without a fall, in one batch.

    Args:
      scenarios, theta, config, model, num_threads, tick: as `record_scenarios` (numba tick: nothing is
        recorded).

    Returns:
      (N,) bool.
    """
    scenarios = list(scenarios)
    if tick == "jax":
        return np.array([bool(np.all(np.asarray(r.alive, bool)))
                         for r in record_scenarios(scenarios, theta, config, model, tick="jax")])
    backend = scenario_backend(config, len(scenarios), model, "numba", num_threads)
    ticks = np.array([scenario_ticks(s, config) for s in scenarios], np.int64)
    run = backend.run_recorded(repeat_theta(theta, len(scenarios)), scenario_episodes(scenarios), ticks)
    return (run.end.ist[:, I.alive] != 0) & ~np.asarray(run.result.diverged, bool)


def simulate(scenario: Scenario, theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None,
             record_qpos: bool = False, tick: Tick = "numba") -> Trajectory:
    """One scenario's `Trajectory`, to its end or its fall: `simulate_batch` of one (the same arguments)."""
    return simulate_batch([scenario], theta, config, model, record_qpos, tick=tick)[0]
