"""One episode's randomness: initial-pose noise, the command schedule, the push schedule, its control latency and
observation noise (`env.randomize`).

Everything a rollout draws comes from one key through `sample_episode`, on every backend, so two rollouts
with the same key (the two members of an antithetic ES pair) see the same start, commands and pushes.
Evaluation scenarios build the same struct from a file (`from_schedules`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hzd_mjx.config import EnvConfig
from hzd_mjx.robot import names

NUM_NOISY_JOINTS = 8  # hip roll, yaw, pitch and knee of both legs get initial noise


@struct.dataclass
class Episode:
    """Schedules of one rollout. Rows are sorted by start time; unused push rows have zero force."""

    joint_noise_rad: jax.Array  # (8,) added to hip roll/yaw/pitch and knee (names.MOTOR_JOINTS minus feet)
    height_noise_m: jax.Array  # () added to the pelvis height
    command_t_s: jax.Array  # (S,) start time of each command segment; the first is 0
    command: jax.Array  # (S, 3) desired (vx, vy) in the heading frame, m/s, and yaw rate, rad/s (+ counter-clockwise)
    push_t_s: jax.Array  # (K,) start of each push
    push_duration_s: jax.Array  # (K,)
    push_force_N: jax.Array  # (K, 3) world-frame force on the pelvis
    latency_steps: jax.Array  # () int32, control latency in physics steps (`task.latency`); 0: none
    obs_noise_scale: jax.Array  # () float32, observation noise times hzd.policy.INPUT_NOISE_STD (`task.noise`)
    noise_seed: jax.Array  # () uint32, the observation noise's seed


NOISY_MOTOR_INDEX = np.array([i for i, j in enumerate(names.MOTOR_JOINTS) if not j.endswith("foot")])


def num_command_segments(cfg: EnvConfig) -> int:
    duration_s = cfg.episode_steps * cfg.physics_dt_s
    if cfg.command_resample_s <= 0:
        return 1
    return max(1, math.ceil(duration_s / cfg.command_resample_s - 1e-9))


def sample_episode(key: jax.Array, cfg: EnvConfig) -> Episode:
    """Draws one training episode: uniform commands (or, with env.command_zero_probability /
    command_edge_probability, components at 0 or at an end of their range), changing every
    env.command_resample_s (each change moved by up to env.command_time_jitter_s), an optional random push
    (paper: none). With those three at 0 the draws are the same as before they existed. The yaw rate
    (env.command_yaw_rate_range) comes from streams of its own (`COMMAND_YAW_STREAM`), so that the other draws
    are the same whatever its range."""
    key_joint, key_height, key_vx, key_vy, key_push, key_push_t, key_push_f, key_push_dir = jax.random.split(key, 8)
    num_segments = num_command_segments(cfg)
    vx = jax.random.uniform(key_vx, (num_segments,), minval=cfg.command_vx_range[0], maxval=cfg.command_vx_range[1])
    vy = jax.random.uniform(key_vy, (num_segments,), minval=cfg.command_vy_range[0], maxval=cfg.command_vy_range[1])
    if cfg.command_zero_probability > 0 or cfg.command_edge_probability > 0:
        key_kind_x, key_kind_y = jax.random.split(jax.random.fold_in(key, COMMAND_KIND_STREAM))
        vx = _zero_or_edge(key_kind_x, vx, cfg.command_vx_range, cfg)
        vy = _zero_or_edge(key_kind_y, vy, cfg.command_vy_range, cfg)
    yaw_rate = _yaw_rates(key, num_segments, cfg)
    pushed = jax.random.bernoulli(key_push, cfg.push_probability)
    magnitude = jax.random.uniform(key_push_f, minval=cfg.push_force_range_N[0], maxval=cfg.push_force_range_N[1])
    heading = jax.random.uniform(key_push_dir, minval=-jnp.pi, maxval=jnp.pi)
    force = jnp.where(pushed, magnitude, 0.0) * jnp.array([jnp.cos(heading), jnp.sin(heading), 0.0])
    return Episode(
        joint_noise_rad=cfg.init_joint_noise_rad * jax.random.uniform(key_joint, (NUM_NOISY_JOINTS,), minval=-1.0, maxval=1.0),
        height_noise_m=cfg.init_height_noise_m * jax.random.uniform(key_height, (), minval=-1.0, maxval=0.0),
        command_t_s=_command_times(key, num_segments, cfg),
        command=jnp.stack([vx, vy, yaw_rate], axis=-1),
        push_t_s=jax.random.uniform(key_push_t, (1,), minval=cfg.push_time_range_s[0], maxval=cfg.push_time_range_s[1]),
        push_duration_s=jnp.full((1,), cfg.push_duration_s),
        push_force_N=force[None, :],
        **_sensing(key, cfg),
    )


COMMAND_TIME_STREAM = 0x74696D65  # fold_in data of the command times' jitter ("time"): the other draws are kept


def _command_times(key: jax.Array, num_segments: int, cfg: EnvConfig) -> jax.Array:
    """(S,) start times of the command segments: 0, then every cfg.command_resample_s, each change moved by
    uniform(-cfg.command_time_jitter_s, +cfg.command_time_jitter_s) (jitter < resample / 2 keeps them ordered)."""
    times = jnp.arange(num_segments, dtype=jnp.float32) * max(cfg.command_resample_s, 0.0)
    if cfg.command_time_jitter_s > 0 and num_segments > 1:
        jitter = jax.random.uniform(jax.random.fold_in(key, COMMAND_TIME_STREAM), (num_segments,),
                                    minval=-cfg.command_time_jitter_s, maxval=cfg.command_time_jitter_s)
        times = times + jitter.at[0].set(0.0)
    return times


COMMAND_YAW_STREAM = 0x79617772  # fold_in data of the yaw-rate draws ("yawr"): the other draws are kept
COMMAND_YAW_KIND_STREAM = 0x79617773  # ... and of their zero / edge draws ("yaws")


def _yaw_rates(key: jax.Array, num_segments: int, cfg: EnvConfig) -> jax.Array:
    """(S,) commanded yaw rates, rad/s: uniform over cfg.command_yaw_rate_range, 0 or at an end of it with
    the zero / edge probabilities, each from a key folded from the episode's."""
    low, high = cfg.command_yaw_rate_range
    yaw_rate = jax.random.uniform(jax.random.fold_in(key, COMMAND_YAW_STREAM), (num_segments,), minval=low, maxval=high)
    if cfg.command_zero_probability > 0 or cfg.command_edge_probability > 0:
        yaw_rate = _zero_or_edge(jax.random.fold_in(key, COMMAND_YAW_KIND_STREAM), yaw_rate, (low, high), cfg)
    return yaw_rate


COMMAND_KIND_STREAM = 0x636D6473  # fold_in data of the zero / edge draws ("cmds"): the uniform draws are kept


def _zero_or_edge(key: jax.Array, uniform: jax.Array, value_range, cfg: EnvConfig) -> jax.Array:
    """(S,) command components: each 0 with cfg.command_zero_probability, an end of value_range with
    cfg.command_edge_probability (low or high, equally likely), else its uniform draw."""
    key_kind, key_end = jax.random.split(key)
    kind = jax.random.uniform(key_kind, uniform.shape)
    end = jnp.where(jax.random.bernoulli(key_end, 0.5, uniform.shape), value_range[1], value_range[0])
    zero_p, edge_p = cfg.command_zero_probability, cfg.command_edge_probability
    return jnp.where(kind < zero_p, 0.0, jnp.where(kind < zero_p + edge_p, end, uniform)).astype(uniform.dtype)


SENSING_STREAM = 0x73656E73  # fold_in data of the latency and noise draws ("sens"): the other draws are kept


def latency_steps(latency_s, physics_dt_s: float):
    """A latency in whole physics steps (int32, rounded), as an episode holds it."""
    return jnp.round(jnp.asarray(latency_s, jnp.float32) / jnp.float32(physics_dt_s)).astype(jnp.int32)


def _sensing(key: jax.Array, cfg: EnvConfig) -> dict:
    """The episode's latency_steps, obs_noise_scale and noise_seed, from a key folded from the episode's."""
    key_latency, key_scale, key_seed = jax.random.split(jax.random.fold_in(key, SENSING_STREAM), 3)
    ranges = cfg.randomize
    latency = jax.random.uniform(key_latency, minval=ranges.latency_s[0], maxval=ranges.latency_s[1])
    scale = jax.random.uniform(key_scale, minval=ranges.obs_noise_scale[0], maxval=ranges.obs_noise_scale[1])
    return {"latency_steps": latency_steps(latency, cfg.physics_dt_s), "obs_noise_scale": scale,
            "noise_seed": jax.random.bits(key_seed, (), jnp.uint32)}


MODEL_SLOT_STREAM = 0x6D6F6465  # fold_in data of the model draw ("mode"): the episode's other draws are kept


def model_slot(key: jax.Array, num_models: int) -> jax.Array:
    """() int32 in [0, num_models): which of a pool of randomized models (`env.randomize`) the episode of this
    key walks on. From the same key as `sample_episode`, so both members of an antithetic pair get the same."""
    return jax.random.randint(jax.random.fold_in(key, MODEL_SLOT_STREAM), (), 0, num_models)


def from_schedules(commands: np.ndarray, pushes: np.ndarray) -> Episode:
    """An evaluation episode without noise or latency: commands (S, 4) rows [t, vx, vy, yaw_rate] (s, m/s, m/s,
    rad/s); pushes (K, 5) [t, dur, fx, fy, fz]."""
    commands = np.asarray(commands, dtype=np.float32)
    if commands.ndim != 2 or commands.shape[1] != 4:
        raise ValueError(f"episode: expected command rows [t, vx, vy, yaw_rate] of shape (S, 4), got {commands.shape}")
    pushes = np.asarray(pushes, dtype=np.float32).reshape(-1, 5)
    if pushes.shape[0] == 0:
        pushes = np.zeros((1, 5), dtype=np.float32)
    return Episode(
        joint_noise_rad=jnp.zeros(NUM_NOISY_JOINTS),
        height_noise_m=jnp.zeros(()),
        command_t_s=jnp.asarray(commands[:, 0]),
        command=jnp.asarray(commands[:, 1:4]),
        push_t_s=jnp.asarray(pushes[:, 0]),
        push_duration_s=jnp.asarray(pushes[:, 1]),
        push_force_N=jnp.asarray(pushes[:, 2:5]),
        latency_steps=jnp.zeros((), jnp.int32),
        obs_noise_scale=jnp.zeros((), jnp.float32),
        noise_seed=jnp.zeros((), jnp.uint32),
    )


def command_at(episode: Episode, time_s: jax.Array) -> jax.Array:
    """(3,) the command (vx, vy, yaw_rate) in force at time_s (piecewise constant)."""
    index = jnp.sum(episode.command_t_s <= time_s) - 1
    return episode.command[jnp.clip(index, 0, episode.command.shape[0] - 1)]


def commanded_heading(episode: Episode, time_s: jax.Array) -> jax.Array:
    """() rad: the integral of the commanded yaw rate from t = 0 to time_s (the heading an episode that starts
    facing world +x is commanded to have)."""
    starts = episode.command_t_s
    ends = jnp.concatenate([starts[1:], jnp.full((1,), jnp.inf, starts.dtype)])
    overlap = jnp.clip(jnp.minimum(ends, time_s) - starts, 0.0, None)
    return jnp.sum(overlap * episode.command[:, 2])


def push_force_at(episode: Episode, time_s: jax.Array) -> jax.Array:
    """(3,) the sum of the pushes active at time_s, N."""
    active = (time_s >= episode.push_t_s) & (time_s < episode.push_t_s + episode.push_duration_s)
    return jnp.sum(jnp.where(active[:, None], episode.push_force_N, 0.0), axis=0)


def initial_qpos(standing_qpos: jax.Array, layout: names.Layout, episode: Episode) -> jax.Array:
    """The standing keyframe with the episode's joint and height noise added."""
    motor_qpos = layout.joint_qpos[list(names.MOTOR_IN_JOINTS)][NOISY_MOTOR_INDEX]
    qpos = jnp.asarray(standing_qpos)
    qpos = qpos.at[motor_qpos].add(episode.joint_noise_rad.astype(qpos.dtype))
    return qpos.at[2].add(episode.height_noise_m.astype(qpos.dtype))
