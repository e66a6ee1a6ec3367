"""One control tick of the walking task for ONE robot: controller, PD targets, reward, termination.

Both physics backends drive this same code: they read MuJoCo's arrays into a `RobotState`, call
`Task.tick`, write the returned servo controls and push force, and advance physics `substeps` steps (with the
episode's control latency, `task.latency`, the controls reach the actuators later).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hzd_mjx.hzd import policy as policy_lib
from hzd_mjx.config import Config, RewardConfig
from hzd_mjx.hzd import controller as hzd_controller
from hzd_mjx.hzd.pd import pd_torque
from hzd_mjx.robot import names
from hzd_mjx.task import episode as episode_lib
from hzd_mjx.task import noise as noise_lib
from hzd_mjx.task import reward as reward_lib
from hzd_mjx.task import termination
from hzd_mjx.types import PDTargets, RobotState

# A rollout whose physics diverged gets this return: rewards are >= 0 (weights are checked >= 0), so no
# rollout that stayed finite can score lower.
WORST_RETURN = 0.0
# The task's reward terms: the paper's 8 per-tick terms, then the per-step tracking terms.
TASK_TERMS = RewardConfig.TERMS + RewardConfig.STEP_TERMS


@struct.dataclass
class Carry:
    """A rollout's running totals and controller state."""

    controller: hzd_controller.ControllerState
    alive: jax.Array  # () bool, not fallen, not diverged
    num_ticks: jax.Array  # () int32, ticks survived
    total: jax.Array  # () sum of rewards while alive
    terms: jax.Array  # (10,) sums of the unweighted reward terms while alive, TASK_TERMS order
    diverged: jax.Array  # () bool, the physics produced NaN/inf or reset itself


@struct.dataclass
class RolloutResult:
    """Per-rollout outcome, batched over rollouts by the backends."""

    total_return: jax.Array  # () sum of rewards (WORST_RETURN if diverged)
    length_steps: jax.Array  # () physics steps survived
    terms: jax.Array  # (10,) per-tick means of the unweighted reward terms, TASK_TERMS order
    diverged: jax.Array  # () bool


def servo_controls(targets: PDTargets) -> jax.Array:
    """(3, 10) controls of the u0, kp and kd servos of `robot.cassie.add_pd_actuators`."""
    u0 = targets.kp * targets.q_des + targets.kd * targets.dq_des + targets.tau_ff
    return jnp.stack([u0, -targets.kp, -targets.kd])


def _sanitise(robot: RobotState, finite: jax.Array) -> RobotState:
    """Replaces a diverged robot's state by zeros so that no NaN enters the controller."""
    return jax.tree.map(lambda x: jnp.where(finite, jnp.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0), 0.0), robot)


@dataclasses.dataclass(frozen=True)
class Task:
    """The task's fixed parts: config, index layout, policy. Its methods are pure and per-robot."""

    config: Config
    layout: names.Layout
    policy: policy_lib.Policy

    @property
    def torque_limit(self) -> np.ndarray:
        return self.layout.motor_torque_limit.astype(np.float32)

    def sample_episode(self, key: jax.Array) -> episode_lib.Episode:
        return episode_lib.sample_episode(key, self.config.env)

    def start(self, theta: jax.Array, episode: episode_lib.Episode, robot: RobotState) -> Carry:
        command = episode_lib.command_at(episode, robot.time_s)
        controller = hzd_controller.init_state(self.config.controller, robot, command)
        return Carry(
            controller=controller,
            alive=jnp.asarray(True),
            num_ticks=jnp.asarray(0, jnp.int32),
            total=jnp.asarray(0.0, jnp.float32),
            terms=jnp.zeros((len(TASK_TERMS),), jnp.float32),
            diverged=jnp.asarray(False),
        )

    def tick(self, theta: jax.Array, carry: Carry, robot: RobotState, episode: episode_lib.Episode,
             finite: jax.Array) -> tuple[Carry, jax.Array, jax.Array]:
        """One control tick at robot.time_s.

        Args:
          theta: (num_params,) policy parameters.
          carry: the rollout so far.
          robot: the robot now (after the previous tick's physics steps).
          episode: the rollout's schedules.
          finite: () bool, the backend found the physics state finite and not reset.
        Returns:
          carry, servo controls (3, 10) to hold until the next tick, pelvis push force (3,) N.
        """
        cfg = self.config
        diverged = carry.diverged | ~finite
        robot = _sanitise(robot, finite)
        command = episode_lib.command_at(episode, robot.time_s)
        alive = carry.alive & ~diverged & ~termination.terminated(cfg.env, robot)

        controller, targets = hzd_controller.tick(cfg.controller, self.policy, theta, carry.controller, robot,
                                                  command, cfg.env.control_dt_s, self.input_noise(episode, robot))
        motor = jnp.asarray(names.MOTOR_IN_JOINTS)
        torque = pd_torque(targets, robot.joint_q[motor], robot.joint_dq[motor], self.torque_limit)
        terms = jnp.concatenate([reward_lib.reward_terms(cfg.reward, robot, command, torque, controller.heading_d),
                                 reward_lib.step_terms(cfg.reward, controller.avg_error)])
        reward = jnp.dot(reward_lib.weight_vector(cfg.reward, TASK_TERMS), terms) + cfg.reward.alive_bonus

        carry = Carry(
            controller=controller,
            alive=alive,
            num_ticks=carry.num_ticks + alive.astype(jnp.int32),
            total=carry.total + jnp.where(alive, reward, 0.0),
            terms=carry.terms + jnp.where(alive, terms, 0.0),
            diverged=diverged,
        )
        servo = jnp.where(alive, servo_controls(targets), 0.0)
        force = jnp.where(alive, episode_lib.push_force_at(episode, robot.time_s), 0.0)
        return carry, servo, force

    def input_noise(self, episode: episode_lib.Episode, robot: RobotState) -> jax.Array | None:
        """(12,) the policy inputs' observation noise at robot.time_s (`task.noise`, the tick index from the
        float32 clock), or None where `env.randomize.obs_noise_scale` is off (the tick then has no noise term)."""
        if not self.config.env.randomize.noise_enabled:
            return None
        tick = jnp.round(robot.time_s / jnp.float32(self.config.env.control_dt_s)).astype(jnp.int32)
        return noise_lib.input_noise(episode.noise_seed, tick, episode.obs_noise_scale)

    def result(self, carry: Carry) -> RolloutResult:
        ticks = jnp.maximum(carry.num_ticks, 1).astype(jnp.float32)
        return RolloutResult(
            total_return=jnp.where(carry.diverged, WORST_RETURN, carry.total),
            length_steps=carry.num_ticks * self.config.env.substeps,
            terms=carry.terms / ticks,
            diverged=carry.diverged,
        )


def make_task(config: Config, layout: names.Layout) -> Task:
    return Task(config=config, layout=layout, policy=policy_lib.make_policy(config.policy))
