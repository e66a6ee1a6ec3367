"""`task/noise.py` compiled: the policy inputs' observation noise, the same numbers to the bit. uint32 arithmetic
is done in uint64 and masked to 32 bits (numba widens small integers)."""

from __future__ import annotations

import numba
import numpy as np

from hzd_mjx.hzd.policy import INPUT_NOISE_STD
from hzd_mjx.task.noise import FMIX_MULTIPLIERS, NUM_UNIFORMS, SQRT3, UNIFORM_BITS

_MASK = np.uint64(0xFFFFFFFF)
_M0, _M1 = np.uint64(FMIX_MULTIPLIERS[0]), np.uint64(FMIX_MULTIPLIERS[1])
_S13, _S16, _SHIFT = np.uint64(13), np.uint64(16), np.uint64(32 - UNIFORM_BITS)
_NUM_UNIFORMS = np.uint64(NUM_UNIFORMS)
_UNIT = np.float32(2.0 ** -UNIFORM_BITS)
_SQRT3 = np.float32(SQRT3)
_STD = np.asarray(INPUT_NOISE_STD, np.float32)


@numba.njit(cache=True, inline="always")
def fmix32(h):
    """murmur3's 32-bit finaliser of h (uint64 < 2^32)."""
    h = h ^ (h >> _S16)
    h = (h * _M0) & _MASK
    h = h ^ (h >> _S13)
    h = (h * _M1) & _MASK
    return h ^ (h >> _S16)


@numba.njit(cache=True, inline="always")
def uniform(seed, counter):
    """`noise.uniform`: float32 in [0, 1) of seed and counter (uint64 < 2^32)."""
    h = fmix32(fmix32(counter) ^ seed)
    return np.float32(h >> _SHIFT) * _UNIT


@numba.njit(cache=True, inline="always")
def gauss(seed, counter):
    """`noise.gauss`: float32, mean 0 and variance 1, from counters 4 counter .. 4 counter + 3."""
    base = (counter * _NUM_UNIFORMS) & _MASK
    total = uniform(seed, base)
    for j in range(1, NUM_UNIFORMS):
        total = total + uniform(seed, (base + np.uint64(j)) & _MASK)
    return (total - np.float32(2.0)) * _SQRT3


@numba.njit(cache=True, inline="always")
def input_noise(seed, tick, scale, out):
    """`noise.input_noise` into out (12,): the raw inputs' noise at tick for the noise seed (a uint32 value) and
    the scale (float32), as float32 numbers."""
    seed, first = np.uint64(seed) & _MASK, np.uint64(tick) * np.uint64(out.shape[0])
    scale = np.float32(scale)
    for i in range(out.shape[0]):
        out[i] = gauss(seed, (first + np.uint64(i)) & _MASK) * _STD[i] * scale
