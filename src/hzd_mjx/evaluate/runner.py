"""Native-MuJoCo simulation of scenarios at the paper's rates, and the step-to-step return map.

Two ticks run the controller (`TICKS`): "numba", the kernel that trains (`backends.native_kernel`, the
default), runs a whole batch of scenarios in one compiled call, one simulation per scenario, each with its
own duration, commands and pushes, and records every control tick into preallocated arrays; "jax", the
reference (`task.core.Task.tick`), runs one scenario at a time with a Python recorder. Physics and PD run at
the config's physics step, the controller at its control step (`suite.eval_config` sets 0.5 ms / 1 ms and
the full collision model). A run is returned as a `Trajectory` sampled at the control rate.
`make_return_map` gives the Poincare map of the gait for the Floquet analysis.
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
from hzd_mjx.config import Config
from hzd_mjx.evaluate.scenarios import Command, Scenario
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.hzd import frames, symmetry
from hzd_mjx.task import core, episode as episode_lib

Tick = Literal["numba", "jax"]
TICKS: tuple[str, ...] = ("numba", "jax")


@functools.lru_cache(maxsize=8)
def scenario_backend(config: Config, num_envs: int, model: mujoco.MjModel | None, tick: str = "jax",
             num_threads: int = 0) -> NativeBackend:
    """One backend (and its compiled tick) per config, batch size, model and tick, reused across runs."""
    model = model if model is not None else common.make_training_model(config)
    return NativeBackend(config, num_envs, num_threads, model=model, tick=tick)


def scenario_episode(scenario: Scenario) -> episode_lib.Episode:
    commands = np.array([[c.t, c.vx, c.vy] for c in scenario.commands], np.float32)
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


def _batched(episode: episode_lib.Episode, count: int) -> episode_lib.Episode:
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *x.shape)), episode)


def scenario_ticks(scenario: Scenario, config: Config) -> int:
    return int(round(scenario.duration_s / config.env.control_dt_s))


def make_trajectory(layout, config: Config, t: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, alive: np.ndarray,
                    stance: np.ndarray, step_start_s: np.ndarray, cmd: np.ndarray, force: np.ndarray,
                    record_qpos: bool) -> Trajectory:
    """A `Trajectory` from per-tick records (T rows): t (s), qpos (T, nq), qvel (T, nv), alive, the
    controller's stance (symmetry.LEFT/RIGHT) and step start time (s), command (T, 2), applied force (T, 3).
    The force reads 0 from the fall on."""
    count = len(t)
    fell = np.maximum.accumulate(np.logical_not(np.asarray(alive, bool))) if count else np.zeros(0, bool)
    rpy = np.asarray(jax.vmap(frames.quat_to_rpy)(jnp.asarray(qpos[:, 3:7]))) if count else np.zeros((0, 3))
    phase = np.clip((t - step_start_s) / config.controller.step_time_s, 0.0, 1.0 - 1e-9)
    return Trajectory(
        t=t, cmd=np.asarray(cmd, float).reshape(count, 2), pelvis_pos=qpos[:, 0:3], pelvis_vel=qvel[:, 0:3], rpy=rpy,
        force=np.where(fell[:, None], 0.0, np.asarray(force, float).reshape(count, 3)), fell=fell,
        joint_q=qpos[:, layout.joint_qpos], joint_dq=qvel[:, layout.joint_qvel],
        stance=np.asarray(stance).astype(int), phase=phase,
        qpos=qpos if record_qpos else None,
    )


class _Recorder:
    """Collects one simulation's samples at every control tick of the JAX tick's loop."""

    def __init__(self, backend: NativeBackend, episode: episode_lib.Episode, sim: int, record_qpos: bool):
        self.backend, self.episode, self.sim, self.record_qpos = backend, episode, sim, record_qpos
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

    def trajectory(self, num_ticks: int | None = None) -> Trajectory:
        """The samples of the first num_ticks ticks (None: all), up to and with the tick of the fall."""
        alive = np.array(self.rows["alive"], bool)[:num_ticks]
        count = int(np.argmin(alive)) + 1 if not alive.all() else len(alive)
        nq, nv = self.backend.model.nq, self.backend.model.nv
        t = np.array(self.rows["t"][:count], float)
        qpos = np.array(self.rows["qpos"][:count]).reshape(count, nq)
        qvel = np.array(self.rows["qvel"][:count]).reshape(count, nv)
        times = jnp.asarray(t, jnp.float32)
        commands = np.asarray(jax.vmap(lambda s: episode_lib.command_at(self.episode, s))(times))
        force = np.asarray(jax.vmap(lambda s: episode_lib.push_force_at(self.episode, s))(times))
        return make_trajectory(self.backend.index.layout, self.backend.config, t, qpos, qvel, alive[:count],
                               self.rows["stance"][:count], np.array(self.rows["step_start"][:count]), commands,
                               force, self.record_qpos)


def simulate_batch(scenarios: Sequence[Scenario], theta: np.ndarray, config: Config,
                   model: mujoco.MjModel | None = None, record_qpos: bool = False, num_threads: int = 0,
                   tick: Tick = "numba", models: Sequence[mujoco.MjModel] | None = None,
                   episode_values: Sequence[dict] | None = None) -> list[Trajectory]:
    """Runs the scenarios as one batch, one simulation each (its own duration, commands and pushes), every
    control tick recorded; each trajectory ends at its fall. theta: (P,) for all, or (N, P).

    tick: "numba", the kernel's compiled rollout, recording into preallocated arrays; "jax", the reference
    tick, vmapped over the batch with a Python recorder (every simulation runs until the longest ends or
    all have fallen; each trajectory is then cut to its own). model: a Cassie model with the PD servos
    (`robot.cassie.add_pd_actuators`), e.g. from another MJCF; None builds the project's model from
    config.env (variant and timestep). num_threads: 0 = all cores. models: numba tick only, the model each
    simulation steps with (e.g. `robot.randomize` copies of model, or of the project's model: the same sizes);
    None: model for all. episode_values: numba tick only, per simulation the `episode_lib.Episode` fields to set
    (`with_values`: latency_steps, obs_noise_scale, noise_seed); None: the scenarios' own (no latency or noise).
    """
    scenarios = list(scenarios)
    if tick not in TICKS:
        raise ValueError(f"simulate: tick must be one of {TICKS}, got {tick!r}")
    backend = scenario_backend(config, len(scenarios), model, tick, num_threads)
    ticks = np.array([scenario_ticks(s, config) for s in scenarios], np.int64)
    thetas, episodes = repeat_theta(theta, len(scenarios)), scenario_episodes(scenarios)
    if episode_values is not None:
        episodes = with_values(episodes, episode_values)
    if tick == "jax":
        if models is not None or episode_values is not None:
            raise ValueError("simulate: models and episode_values (one per simulation) need the numba tick")
        recorders = [_Recorder(backend, jax.tree.map(lambda x: x[b], episodes), b, record_qpos)
                     for b in range(len(scenarios))]
        backend.rollout(thetas, episodes, int(ticks.max()), recorder=lambda *args: [r(*args) for r in recorders])
        return [r.trajectory(int(n)) for r, n in zip(recorders, ticks)]
    if models is not None:
        backend.use_models(list(models))
    try:
        run = backend.run_recorded(thetas, episodes, ticks, capacity=int(ticks.max()))
    finally:  # the backend is cached and shared: the next run steps the nominal model again
        if models is not None:
            backend.use_models(None)
    record, nq = run.recording, backend.model.nq
    trajectories = []
    for b in range(len(scenarios)):
        rows = slice(0, int(record.length[b]))
        state, ticks_b = record.state[b, rows], record.ticks[b, rows]
        t = np.arange(len(state)) * config.env.control_dt_s
        trajectories.append(make_trajectory(
            backend.index.layout, config, t, state[:, :nq].copy(), state[:, nq:].copy(), ticks_b[:, R.alive],
            ticks_b[:, R.stance], ticks_b[:, R.step_start_time_s],
            ticks_b[:, R.command:R.command + 2], ticks_b[:, R.force:R.force + 3],
            record_qpos))
    return trajectories


def survives_batch(scenarios: Sequence[Scenario], theta: np.ndarray, config: Config,
                   model: mujoco.MjModel | None = None, num_threads: int = 0) -> np.ndarray:
    """(N,) bool: which of the scenarios the robot walks to the end without a fall (numba kernel, one
    batch, nothing recorded)."""
    scenarios = list(scenarios)
    backend = scenario_backend(config, len(scenarios), model, "numba", num_threads)
    ticks = np.array([scenario_ticks(s, config) for s in scenarios], np.int64)
    run = backend.run_recorded(repeat_theta(theta, len(scenarios)), scenario_episodes(scenarios), ticks)
    return (run.end.ist[:, I.alive] != 0) & ~np.asarray(run.result.diverged, bool)


def repeat_theta(theta: np.ndarray, count: int) -> np.ndarray:
    theta = np.asarray(theta, np.float32)
    return np.ascontiguousarray(np.broadcast_to(theta, (count, theta.shape[-1])))


def simulate(scenario: Scenario, theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None,
             record_qpos: bool = False, tick: Tick = "numba") -> Trajectory:
    """Runs one scenario with the policy theta (P,); stops at a fall. `simulate_batch` of one."""
    return simulate_batch([scenario], theta, config, model, record_qpos, tick=tick)[0]


# ---------------------------------------------------------------------------------------------
# Poincare return map of the gait.

REDUCED_STATE = ("pelvis_z", "roll", "pitch", "vx", "vy", "vz", "roll_rate", "pitch_rate", "yaw_rate")


def reduced_state(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(9,) the pelvis state at a section: height, roll, pitch, heading-frame velocity, Euler rates.

    Position in the plane and yaw are left out: walking is neutral to them (a shifted or turned gait is
    the same gait), so they would contribute multipliers of 1 that say nothing about stability.
    """
    rpy = np.asarray(frames.quat_to_rpy(jnp.asarray(qpos[3:7])))
    rates = np.asarray(frames.rpy_rates(jnp.asarray(rpy), jnp.asarray(qvel[3:6])))
    c, s = np.cos(rpy[2]), np.sin(rpy[2])
    vx, vy = c * qvel[0] + s * qvel[1], -s * qvel[0] + c * qvel[1]
    return np.array([qpos[2], rpy[0], rpy[1], vx, vy, qvel[2], *rates])


def _apply_reduced(qpos: np.ndarray, qvel: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The full state with its pelvis set to the reduced state x (legs' joints unchanged)."""
    qpos, qvel = qpos.copy(), qvel.copy()
    yaw = float(np.asarray(frames.quat_to_rpy(jnp.asarray(qpos[3:7])))[2])
    roll, pitch = x[1], x[2]
    # ZYX Euler (yaw, then pitch, then roll about the moving axes): q = qz(yaw) qy(pitch) qx(roll).
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    qy = np.array([np.cos(pitch / 2), 0, np.sin(pitch / 2), 0])
    qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0, 0])
    tmp, quat = np.zeros(4), np.zeros(4)
    mujoco.mju_mulQuat(tmp, qz, qy)
    mujoco.mju_mulQuat(quat, tmp, qx)
    qpos[2], qpos[3:7] = x[0], quat
    c, s = np.cos(yaw), np.sin(yaw)
    qvel[0], qvel[1], qvel[2] = c * x[3] - s * x[4], s * x[3] + c * x[4], x[5]
    # Euler rates -> body angular velocity (inverse of frames.rpy_rates).
    roll_rate, pitch_rate, yaw_rate = x[6], x[7], x[8]
    qvel[3] = roll_rate - np.sin(pitch) * yaw_rate
    qvel[4] = np.cos(roll) * pitch_rate + np.sin(roll) * np.cos(pitch) * yaw_rate
    qvel[5] = -np.sin(roll) * pitch_rate + np.cos(roll) * np.cos(pitch) * yaw_rate
    return qpos, qvel


def _constant_speed(speed: float, duration_s: float) -> Scenario:
    return Scenario(name="return_map", duration_s=duration_s, commands=(Command(0.0, speed, 0.0),))


def walk_to_section(theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None, speed: float = 0.5,
                    settle_s: float = 10.0, num_threads: int = 0, phase: float = 0.0):
    """Walks at `speed` m/s on the numba kernel for settle_s, then to the first Poincare section after it:
    the tick at `phase` (tau, 0 <= phase < 1) of a right-stance step (phase 0: the tick it begins). Returns
    (start, period_ticks): the KernelStart (one simulation) entering that tick (its state after the tick
    before, the controller's memory with it), and one stride (two step times) in control ticks. Raises
    RuntimeError if the robot falls before it."""
    dt = config.env.control_dt_s
    if not 0.0 <= phase < 1.0:
        raise ValueError(f"walk_to_section: phase must be in [0, 1), got {phase}")
    scenario = _constant_speed(speed, settle_s + 2.0 + config.controller.step_time_s)
    episode = _batched(scenario_episode(scenario), 1)
    backend = scenario_backend(config, 1, model, "numba", num_threads)
    total = scenario_ticks(scenario, config)
    run = backend.run_recorded(repeat_theta(theta, 1), episode, total, capacity=total)
    ticks = run.recording.ticks[0, :int(run.recording.length[0])]
    t = np.arange(len(ticks)) * dt
    sections = np.flatnonzero((t >= settle_s) & (ticks[:, R.stance] == symmetry.RIGHT)
                              & (np.abs(t - ticks[:, R.step_start_time_s]) < 0.5 * dt) & (ticks[:, R.alive] != 0))
    if not sections.size:
        raise RuntimeError(f"return map: the robot fell before a right-stance section after {settle_s} s at {speed} m/s")
    section = int(sections[0]) + int(round(phase * config.controller.step_time_s / dt))
    if section >= len(ticks) or not ticks[section, R.alive]:
        raise RuntimeError(f"return map: the robot fell before the section after {settle_s} s at {speed} m/s")
    start = backend.run_recorded(repeat_theta(theta, 1), episode, section).end
    return start, int(round(2 * config.controller.step_time_s / dt))


def run_from(theta: np.ndarray, config: Config, model: mujoco.MjModel | None, speed: float, start,
             num_ticks: int, num_threads: int = 0):
    """Continues every simulation of `start` (a KernelStart of m rows) for num_ticks control ticks at a
    constant command of `speed` m/s, as one numba batch: the KernelRun (no recording)."""
    count = len(start.qpos)
    episode = _batched(scenario_episode(_constant_speed(speed, 1.0)), count)
    return scenario_backend(config, count, model, "numba", num_threads).run_recorded(
        repeat_theta(theta, count), episode, num_ticks, start=start)


def make_return_map(theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None, speed: float = 0.5,
                    settle_s: float = 10.0, tick: Tick = "numba"):
    """The gait's stride-to-stride Poincare map on the reduced pelvis state.

    Walks at `speed` m/s for settle_s, then takes the section at the start of a right-stance step
    (tau = 0). The map sends the reduced state x (REDUCED_STATE) at that section, applied to the
    settled full state, to x at the next right-stance section (two steps later, one full period). The
    legs' joints and the controller's memory start from their values on the cycle, so the Jacobian is
    that of the map restricted to the pelvis coordinates.

    Returns (x_star (9,), return_map_fn). With tick "numba", return_map_fn takes x (9,) -> x' (9,) or a
    batch X (m, 9) -> X' (m, 9), simulated as one batch; with "jax", x (9,) -> x' (9,), one simulation
    each call. Raises RuntimeError if the robot falls before the section or within a perturbed stride.
    """
    if tick == "jax":
        return _make_return_map_jax(theta, config, model, speed, settle_s)
    if tick != "numba":
        raise ValueError(f"make_return_map: tick must be one of {TICKS}, got {tick!r}")
    base, period_ticks = walk_to_section(theta, config, model, speed, settle_s)

    def return_map(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        points = np.atleast_2d(x)
        starts = [_apply_reduced(base.qpos[0], base.qvel[0], point) for point in points]
        count = len(points)
        start = base.rows(np.zeros(count, int))
        start = dataclasses.replace(start, qpos=np.stack([q for q, _ in starts]), qvel=np.stack([v for _, v in starts]))
        end = run_from(theta, config, model, speed, start, period_ticks)
        if not np.all(end.end.ist[:, I.alive] != 0) or np.any(end.result.diverged):
            raise RuntimeError("return map: the perturbed gait fell within one stride")
        images = np.stack([reduced_state(q, v) for q, v in zip(end.end.qpos, end.end.qvel)])
        return images if x.ndim == 2 else images[0]

    return reduced_state(base.qpos[0], base.qvel[0]), return_map


def _make_return_map_jax(theta: np.ndarray, config: Config, model: mujoco.MjModel | None, speed: float,
                         settle_s: float):
    """`make_return_map` on the JAX tick, one simulation a call."""
    theta = np.asarray(theta, np.float32)[None]
    backend = scenario_backend(config, 1, model)
    scenario = Scenario(name="return_map", duration_s=settle_s + 2.0, commands=(Command(0.0, speed, 0.0),))
    episode = _batched(scenario_episode(scenario), 1)
    snapshot = {}

    def catch_section(tick, time_s, batch, carry):
        starts_right = int(carry.controller.stance[0]) == symmetry.RIGHT
        just_swapped = abs(time_s - float(carry.controller.step_start_time_s[0])) < 0.5 * config.env.control_dt_s
        if time_s >= settle_s and starts_right and just_swapped and "qpos" not in snapshot and bool(carry.alive[0]):
            snapshot.update(qpos=batch.bind("qpos")[0].copy(), qvel=batch.bind("qvel")[0].copy(), tick=tick)

    # Record the state of the tick at which a right-stance step begins, then restart from it.
    backend.rollout(theta, episode, scenario_ticks(scenario, config), recorder=catch_section)
    if "qpos" not in snapshot:
        raise RuntimeError(f"return map: the robot fell before a right-stance section after {settle_s} s at {speed} m/s")

    # The controller's memory entering the section tick: replay (deterministically) to the tick before.
    carry_box = {}

    def keep_carry(tick, time_s, batch, carry):
        if tick == snapshot["tick"] - 1:
            carry_box["carry"] = carry

    backend.rollout(theta, episode, snapshot["tick"], recorder=keep_carry)
    base_qpos, base_qvel, base_carry = snapshot["qpos"], snapshot["qvel"], carry_box["carry"]
    start_tick = snapshot["tick"]
    period_ticks = int(round(2 * config.controller.step_time_s / config.env.control_dt_s))

    def return_map(x: np.ndarray) -> np.ndarray:
        qpos, qvel = _apply_reduced(base_qpos, base_qvel, np.asarray(x, float))
        out = {}

        def catch(tick, time_s, batch, carry):
            if tick == start_tick + period_ticks:
                out.update(qpos=batch.bind("qpos")[0].copy(), qvel=batch.bind("qvel")[0].copy(),
                           alive=bool(carry.alive[0]))

        backend.rollout(theta, episode, period_ticks + 1, recorder=catch, start=(qpos[None], qvel[None], base_carry, start_tick))
        if not out or not out["alive"]:
            raise RuntimeError("return map: the perturbed gait fell within one stride")
        return reduced_state(out["qpos"], out["qvel"])

    return reduced_state(base_qpos, base_qvel), return_map
