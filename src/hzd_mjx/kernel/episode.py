"""`task/episode.py` compiled: the command and push schedules of a rollout, its latency and noise settings."""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np


class Schedules(NamedTuple):
    """An `Episode`'s schedules as float64 arrays: one rollout's (below), or a batch's with a leading (N,)."""

    command_t_s: np.ndarray  # (S,) start of each command segment, s
    command: np.ndarray  # (S, 3) desired heading-frame (vx, vy), m/s, and yaw rate, rad/s
    push_t_s: np.ndarray  # (K,) start of each push, s
    push_duration_s: np.ndarray  # (K,) s
    push_force_N: np.ndarray  # (K, 3) world-frame force on the pelvis, N
    latency_steps: float  # () control latency, physics steps (a whole number)
    obs_noise_scale: float  # () the observation noise's scale (a float32 value)
    noise_seed: float  # () its seed (a uint32 value)


def schedules(episodes) -> Schedules:
    """The batched schedules (N, ...) of a batched `episode.Episode`, float64 (exact for its int32, uint32 and
    float32 fields), C-contiguous."""
    return Schedules(*(np.ascontiguousarray(np.asarray(getattr(episodes, name), np.float64))
                       for name in Schedules._fields))


@numba.njit(cache=True, inline="always")
def row(batch, b):
    """Simulation b's `Schedules` of batched ones."""
    return Schedules(batch.command_t_s[b], batch.command[b], batch.push_t_s[b], batch.push_duration_s[b],
                     batch.push_force_N[b], batch.latency_steps[b], batch.obs_noise_scale[b], batch.noise_seed[b])


@numba.njit(cache=True, inline="always")
def command_segment(command_t_s, t):
    """`episode.command_at`'s row: the index of the command segment in force at t (callable from Python too)."""
    segment = -1
    for k in range(command_t_s.shape[0]):
        if command_t_s[k] <= t:
            segment += 1
    return min(max(segment, 0), command_t_s.shape[0] - 1)


@numba.njit(cache=True, inline="always")
def command_at(episode, t):
    """`episode.command_at`: the command (vx, vy, yaw_rate) in force at t."""
    segment = command_segment(episode.command_t_s, t)
    return episode.command[segment, 0], episode.command[segment, 1], episode.command[segment, 2]


@numba.njit(cache=True, inline="always")
def push_force_at(episode, t, out):
    """`episode.push_force_at`: the sum (3,) of the pushes active at t, N, into out. A push ends at its
    start plus duration in float32, as the JAX tick computes it."""
    start, duration, force = episode.push_t_s, episode.push_duration_s, episode.push_force_N
    for j in range(out.shape[0]):
        out[j] = 0.0
    for k in range(start.shape[0]):
        end = np.float64(np.float32(start[k]) + np.float32(duration[k]))
        if t >= start[k] and t < end:
            for j in range(out.shape[0]):
                out[j] += force[k, j]
