"""The walking task as a brax environment on MJX, driven end to end by the agent's torques (a PPO baseline).

The same task as the ES trainer runs through the HZD controller: the same Cassie model, reset distribution
(`episode.sample_episode`: joint and height noise, commands, pushes), reward (`reward.reward_terms` weighted
by `reward.weight_vector`, plus `alive_bonus`) and termination (`termination.terminated`, Eq. (15)); only the
controller is replaced by the agent. One env step is one control tick: the action (10,) in [-1, 1] is scaled
to joint torques within each motor's limit (`names.Layout.motor_torque_limit`), sent to Agility's 10 motor
actuators as ctrl = torque / gear, and held for `config.env.substeps` MJX physics steps.

Usage:

    from brax.training.agents.ppo import train as ppo
    from hzd_mjx import config as config_lib
    from hzd_mjx.task import brax_env

    config = config_lib.load_config(None, ["env.model_variant=feet"])  # or a preset path
    env = brax_env.CassieWalkEnv(config)
    # or, by name: brax_env.register(); env = brax.envs.get_environment(brax_env.ENV_NAME, config=config)
    make_policy, params, metrics = ppo.train(env, num_timesteps=10_000_000, num_envs=2048, batch_size=1024,
                                             num_minibatches=32, unroll_length=20,
                                             episode_length=env.episode_length, normalize_observations=True)
    policy = make_policy(params, deterministic=True)  # policy(obs (42,), key) -> (action (10,), extras)

Conventions, where a brax env has to choose:
- Reward and termination are judged at the state the step arrives in; the torque term uses the torques the
  action applied. A step that ends fallen or diverged earns 0, as a fallen robot earns nothing in the task.
- NaN safety: if the physics goes non-finite the step returns the pre-step (finite) physics state with
  done = 1, reward 0 and `metrics['diverged']` = 1, so no NaN reaches the learner.
- The reset key is the episode key: `reset(key)` draws `sample_episode(key, config.env)`, the episode the ES
  backends draw for that key. The Episode rides in `state.info['episode']`; time is read from MuJoCo's
  `data.time`, so brax's AutoResetWrapper (which restores the first physics state but not `info`) replays
  the same episode from t = 0 after a fall. Pass `num_resets_per_eval` to `ppo.train` for fresh draws.
- The env never truncates; brax's EpisodeWrapper does, at the `episode_length` given to `ppo.train`
  (`env.episode_length` is the task's own length in control ticks).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import mujoco

from hzd_mjx.mjx_import import mjx  # before brax, which imports MJX too
from brax import envs as brax_envs  # noqa: E402
from brax.envs import base as brax_base  # noqa: E402

from hzd_mjx.config import Config, ConfigError, RewardConfig
from hzd_mjx.hzd import frames
from hzd_mjx.robot import cassie, names
from hzd_mjx.task import episode as episode_lib
from hzd_mjx.task import observation, reward as reward_lib, termination
from hzd_mjx.types import RobotState

ENV_NAME = "hzd_cassie_walk"

# The observation's blocks, in order, with their sizes (42 in all).
OBSERVATION_BLOCKS = (
    ("pelvis_height_m", 1),
    ("pelvis_quat", 4),  # w, x, y, z
    ("pelvis_linvel_heading_mps", 3),  # vx, vy in the heading frame, then world vz
    ("pelvis_angvel_local_radps", 3),
    ("joint_q_rad", len(names.JOINTS)),
    ("joint_dq_radps", len(names.JOINTS)),
    ("command", 3),  # desired (vx, vy) in the heading frame, m/s, and yaw rate, rad/s
)
OBSERVATION_SIZE = sum(size for _, size in OBSERVATION_BLOCKS)
ACTION_SIZE = len(names.ACTUATORS)
METRIC_NAMES = tuple(f"reward_{name}" for name in RewardConfig.TERMS) + ("diverged",)


def make_env_model(config: Config) -> mujoco.MjModel:
    """Cassie at the config's physics step and solver settings, with Agility's 10 motors and no PD servos."""
    env = config.env
    return cassie.make_model(env.model_variant, env.physics_dt_s, env.solver_iterations, env.ls_iterations)


def observe(robot: RobotState, command: jax.Array) -> jax.Array:
    """(OBSERVATION_SIZE,) proprioceptive observation of one robot, blocks as in OBSERVATION_BLOCKS.

    Phase-free (no clock) and without the horizontal position; non-finite entries become 0.
    """
    yaw = frames.quat_to_rpy(robot.pelvis_quat)[2]
    linvel = jnp.concatenate([frames.heading_velocity(robot.pelvis_linvel, yaw), robot.pelvis_linvel[2:3]])
    obs = jnp.concatenate([robot.pelvis_pos[2:3], robot.pelvis_quat, linvel, robot.pelvis_angvel, robot.joint_q,
                           robot.joint_dq, jnp.asarray(command, jnp.float32)])
    return jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)


def action_to_torque(action: jax.Array, torque_limit: jax.Array) -> jax.Array:
    """(10,) action, clipped to [-1, 1] -> (10,) joint-side torques, N m: action * torque_limit."""
    return jnp.clip(action, -1.0, 1.0) * torque_limit


class CassieWalkEnv(brax_base.Env):
    """The walking task for ONE robot as a brax Env (MJX physics); batch it with brax's wrappers.

    reset(key) -> State with pipeline_state an mjx.Data, obs (42,), reward 0, done 0, metrics
    METRIC_NAMES -> (), info {'episode': Episode}; its mjx.Data has the positions (kinematics, COM) computed.
    step(state, action (10,)) -> State one control tick later.
    """

    def __init__(self, config: Config, model: mujoco.MjModel | None = None):
        """config: the task (env, reward); model: a Cassie MjModel with Agility's names and timestep
        config.env.physics_dt_s (default: `make_env_model(config)`); extra actuators (e.g. the PD servos of
        `backends.common.make_training_model`) are left at zero control."""
        config.check()
        if config.env.randomize.enabled:  # a torque-driven baseline: no pool, latency or observation noise here
            raise ConfigError("config: env.randomize: the brax env (a torque-driven baseline) does not randomize; "
                              "train with the ES backends (native or mjx) instead")
        self._config = config
        self._model = make_env_model(config) if model is None else model
        if abs(self._model.opt.timestep - config.env.physics_dt_s) > 1e-12:
            raise ValueError(f"the model's timestep {self._model.opt.timestep} s differs from "
                             f"env.physics_dt_s = {config.env.physics_dt_s} s")
        self._layout = names.make_layout(self._model)
        self._mjx_model = mjx.put_model(self._model)
        self._standing_qpos = np.asarray(cassie.standing_qpos(self._model), np.float32)
        self._torque_limit = np.asarray(self._layout.motor_torque_limit, np.float32)
        self._gear = np.asarray(self._layout.motor_gear, np.float32)
        self._weights = np.asarray(reward_lib.weight_vector(config.reward))

    # -----------------------------------------------------------------------------------------
    @property
    def config(self) -> Config:
        return self._config

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._model

    @property
    def layout(self) -> names.Layout:
        return self._layout

    @property
    def torque_limit(self) -> np.ndarray:
        """(10,) joint-side torque limit of each motor, N m (names.ACTUATORS order)."""
        return self._torque_limit

    @property
    def observation_size(self) -> int:
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Seconds per env step (one control tick)."""
        return self._config.env.control_dt_s

    @property
    def episode_length(self) -> int:
        """The task's episode length in env steps (control ticks)."""
        return self._config.env.num_ticks

    # -----------------------------------------------------------------------------------------
    def _tick_time_s(self, data: mjx.Data) -> jax.Array:
        """data.time rounded to the control grid, so float32 drift cannot shift a command or push edge."""
        dt = self._config.env.control_dt_s
        return jnp.round(data.time / dt) * dt

    def _robot(self, data: mjx.Data) -> RobotState:
        return observation.robot_state(self._layout, self._tick_time_s(data), data.qpos, data.qvel, data.site_xpos,
                                       data.subtree_com)

    def reset(self, rng: jax.Array) -> brax_base.State:
        episode = episode_lib.sample_episode(rng, self._config.env)
        qpos = episode_lib.initial_qpos(jnp.asarray(self._standing_qpos), self._layout, episode)
        data = mjx.make_data(self._mjx_model).replace(qpos=qpos)
        # The position stages only: every mjx.step begins with the full forward pass, and these stages compile
        # in a fraction of its time (reset is compiled apart from step, by PPO as by the user).
        data = mjx.com_pos(self._mjx_model, mjx.kinematics(self._mjx_model, data))
        robot = self._robot(data)
        obs = observe(robot, episode_lib.command_at(episode, robot.time_s))
        zero = jnp.zeros((), jnp.float32)
        return brax_base.State(pipeline_state=data, obs=obs, reward=zero, done=zero,
                               metrics={name: zero for name in METRIC_NAMES}, info={"episode": episode})

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        cfg = self._config
        model, layout = self._mjx_model, self._layout
        episode = state.info["episode"]
        before = state.pipeline_state

        torque = action_to_torque(action, jnp.asarray(self._torque_limit))
        force = episode_lib.push_force_at(episode, self._tick_time_s(before))
        data = before.replace(ctrl=before.ctrl.at[layout.motor_actuator].set(torque / self._gear),
                              xfrc_applied=before.xfrc_applied.at[layout.pelvis_body, :3].set(force))
        data = jax.lax.fori_loop(0, cfg.env.substeps, lambda _, d: mjx.step(model, d), data)
        finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        data = jax.tree.map(lambda new, old: jnp.where(finite, new, old), data, before)

        robot = self._robot(data)
        command = episode_lib.command_at(episode, robot.time_s)
        alive = finite & ~termination.terminated(cfg.env, robot)
        heading_d = episode_lib.commanded_heading(episode, robot.time_s)
        terms = jnp.where(alive, reward_lib.reward_terms(cfg.reward, robot, command, torque, heading_d), 0.0)
        reward = jnp.where(alive, jnp.dot(jnp.asarray(self._weights), terms) + cfg.reward.alive_bonus, 0.0)

        metrics = {f"reward_{name}": terms[i] for i, name in enumerate(RewardConfig.TERMS)}
        metrics["diverged"] = (~finite).astype(jnp.float32)
        return state.replace(pipeline_state=data, obs=observe(robot, command), reward=reward.astype(jnp.float32),
                             done=(~alive).astype(jnp.float32), metrics=metrics)


def register(name: str = ENV_NAME) -> None:
    """Adds CassieWalkEnv to brax's registry: then `brax.envs.get_environment(name, config=config)`."""
    brax_envs.register_environment(name, CassieWalkEnv)
