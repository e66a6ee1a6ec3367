"""Native-MuJoCo simulation of one scenario at the paper's rates, and the step-to-step return map.

`simulate` runs the trained controller in one native simulation (physics and PD at the config's physics
step, the controller at its control step; `suite.eval_config` sets 0.5 ms / 1 ms and the full collision
model) and records a `Trajectory` at the control rate. `make_return_map` gives the Poincare map of the
gait for the Floquet analysis.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.backends import common
from hzd_mjx.backends.native import NativeBackend
from hzd_mjx.config import Config
from hzd_mjx.evaluate.scenarios import Command, Scenario
from hzd_mjx.evaluate.trajectory import Trajectory
from hzd_mjx.hzd import frames, symmetry
from hzd_mjx.task import core, episode as episode_lib


@functools.lru_cache(maxsize=8)
def _backend(config: Config, num_envs: int, model: mujoco.MjModel | None) -> NativeBackend:
    """One backend (and its compiled tick) per config, batch size and model, reused across runs."""
    return NativeBackend(config, num_envs, 1, model=model if model is not None else common.make_training_model(config))


def scenario_episode(scenario: Scenario) -> episode_lib.Episode:
    commands = np.array([[c.t, c.vx, c.vy] for c in scenario.commands], np.float32)
    pushes = np.array([[p.t, p.duration_s, *p.force_N] for p in scenario.pushes], np.float32).reshape(-1, 5)
    return episode_lib.from_schedules(commands, pushes)


def _batched(episode: episode_lib.Episode, count: int) -> episode_lib.Episode:
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (count, *x.shape)), episode)


class _Recorder:
    """Collects one simulation's samples at every control tick."""

    def __init__(self, backend: NativeBackend, episode: episode_lib.Episode, sim: int, record_qpos: bool):
        self.backend, self.episode, self.sim, self.record_qpos = backend, episode, sim, record_qpos
        self.rows: dict[str, list] = {k: [] for k in ("t", "qpos", "qvel", "alive", "stance", "phase")}

    def __call__(self, tick: int, time_s: float, batch, carry: core.Carry) -> None:
        controller = carry.controller
        rows = self.rows
        rows["t"].append(time_s)
        rows["qpos"].append(batch.bind("qpos")[self.sim].copy())
        rows["qvel"].append(batch.bind("qvel")[self.sim].copy())
        rows["alive"].append(bool(carry.alive[self.sim]))
        # The controller's stance (symmetry.LEFT/RIGHT) -> the trajectory's (0 right, 1 left).
        rows["stance"].append(0 if int(controller.stance[self.sim]) == symmetry.RIGHT else 1)
        step_time = self.backend.config.controller.step_time_s
        tau = (time_s - float(controller.step_start_time_s[self.sim])) / step_time  # float32 start time
        rows["phase"].append(min(max(tau, 0.0), 1.0 - 1e-9))

    def trajectory(self) -> Trajectory:
        layout = self.backend.index.layout
        qpos, qvel = np.array(self.rows["qpos"]), np.array(self.rows["qvel"])
        t = np.array(self.rows["t"])
        commands = np.array([np.asarray(episode_lib.command_at(self.episode, s)) for s in t]) if len(t) else np.zeros((0, 2))
        force = np.array([np.asarray(episode_lib.push_force_at(self.episode, s)) for s in t]) if len(t) else np.zeros((0, 3))
        rpy = np.array([np.asarray(frames.quat_to_rpy(q)) for q in qpos[:, 3:7]]) if len(t) else np.zeros((0, 3))
        alive = np.array(self.rows["alive"], bool)
        fell = np.logical_not(alive)
        fell = np.maximum.accumulate(fell) if len(fell) else fell
        force = np.where(fell[:, None], 0.0, force)
        return Trajectory(
            t=t, cmd=commands, pelvis_pos=qpos[:, 0:3], pelvis_vel=qvel[:, 0:3], rpy=rpy, force=force, fell=fell,
            joint_q=qpos[:, layout.joint_qpos], joint_dq=qvel[:, layout.joint_qvel],
            stance=np.array(self.rows["stance"], int), phase=np.array(self.rows["phase"]),
            qpos=qpos if self.record_qpos else None,
        )


def simulate(scenario: Scenario, theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None,
             record_qpos: bool = False) -> Trajectory:
    """Runs one scenario with the policy theta (P,); stops at a fall.

    model: a Cassie model with the PD servos (`robot.cassie.add_pd_actuators`), e.g. from another MJCF;
    None builds the project's model from config.env (variant and timestep).
    """
    backend = _backend(config, 1, model)
    episode = scenario_episode(scenario)
    recorder = _Recorder(backend, episode, 0, record_qpos)
    num_ticks = int(round(scenario.duration_s / config.env.control_dt_s))
    backend.rollout(np.asarray(theta, np.float32)[None], _batched(episode, 1), num_ticks, recorder=recorder)
    return recorder.trajectory()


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


def make_return_map(theta: np.ndarray, config: Config, model: mujoco.MjModel | None = None, speed: float = 0.5,
                    settle_s: float = 10.0):
    """The gait's stride-to-stride Poincare map on the reduced pelvis state.

    Walks at `speed` m/s for settle_s, then takes the section at the start of a right-stance step
    (tau = 0). The map sends the reduced state x (REDUCED_STATE) at that section, applied to the
    settled full state, to x at the next right-stance section (two steps later, one full period). The
    legs' joints and the controller's memory start from their values on the cycle, so the Jacobian is
    that of the map restricted to the pelvis coordinates.

    Returns (x_star (9,), return_map_fn): x (9,) -> x' (9,) numpy, on one native simulation each call.
    Raises RuntimeError if the robot falls before the section.
    """
    theta = np.asarray(theta, np.float32)[None]
    backend = _backend(config, 1, model)
    scenario = Scenario(name="return_map", duration_s=settle_s + 2.0, commands=(Command(0.0, speed, 0.0),))
    episode = _batched(scenario_episode(scenario), 1)
    snapshot = {}

    def catch_section(tick, time_s, batch, carry):
        starts_right = int(carry.controller.stance[0]) == symmetry.RIGHT
        just_swapped = abs(time_s - float(carry.controller.step_start_time_s[0])) < 0.5 * config.env.control_dt_s
        if time_s >= settle_s and starts_right and just_swapped and "qpos" not in snapshot and bool(carry.alive[0]):
            snapshot.update(qpos=batch.bind("qpos")[0].copy(), qvel=batch.bind("qvel")[0].copy(), tick=tick)

    # Record the state of the tick at which a right-stance step begins, then restart from it.
    backend.rollout(theta, episode, int(round(scenario.duration_s / config.env.control_dt_s)), recorder=catch_section)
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
