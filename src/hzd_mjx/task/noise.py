"""Observation noise on the policy's inputs (`env.randomize.obs_noise_scale`), counter-based: a noise value is a
function of (the episode's noise seed, the tick, the input) alone, so the numba twin (`kernel.noise`) draws the
same numbers, to the bit, and a rollout's noise does not depend on the batch it runs in.

    noise = input_noise(seed, tick, scale)   # (12,) float32: INPUT_NOISE_STD * scale * z, z ~ N(0, 1)

z = (u0 + u1 + u2 + u3 - 2) sqrt(3): four uniforms, each the top 22 bits of murmur3's 32-bit finaliser applied
twice, fmix32(fmix32(counter) ^ seed), so that their sum is exact in float32. z has a normal distribution's mean
and variance, is bounded (|z| <= 2 sqrt(3)) and has kurtosis 2.4 (a normal's: 3).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from hzd_mjx.hzd.policy import INPUT_NOISE_STD, NUM_INPUTS

NUM_UNIFORMS = 4  # uniforms summed per normal number
UNIFORM_BITS = 22  # bits per uniform: four of them sum exactly in float32's 24-bit significand
FMIX_MULTIPLIERS = (0x85EBCA6B, 0xC2B2AE35)  # murmur3's fmix32
SQRT3 = np.float32(np.sqrt(3.0))


def fmix32(h: jax.Array) -> jax.Array:
    """murmur3's 32-bit finaliser of uint32 h (any shape)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(FMIX_MULTIPLIERS[0])
    h = h ^ (h >> 13)
    h = h * jnp.uint32(FMIX_MULTIPLIERS[1])
    return h ^ (h >> 16)


def uniform(seed: jax.Array, counter: jax.Array) -> jax.Array:
    """float32 in [0, 1), a multiple of 2^-22, of uint32 seed and counter (any shape)."""
    h = fmix32(fmix32(counter) ^ seed)
    return (h >> (32 - UNIFORM_BITS)).astype(jnp.float32) * jnp.float32(2.0 ** -UNIFORM_BITS)


def gauss(seed: jax.Array, counter: jax.Array) -> jax.Array:
    """float32, mean 0 and variance 1 (module docstring), from the uniforms of counters 4 counter .. 4 counter + 3
    (uint32, wrapping)."""
    base = counter * jnp.uint32(NUM_UNIFORMS)
    total = uniform(seed, base)
    for j in range(1, NUM_UNIFORMS):
        total = total + uniform(seed, base + jnp.uint32(j))
    return (total - jnp.float32(2.0)) * SQRT3


def input_noise(seed: jax.Array, tick: jax.Array, scale: jax.Array) -> jax.Array:
    """(12,) float32: the noise added to the raw inputs (`hzd.policy.INPUT_NAMES` order, physical units) at tick
    (the tick index, time / control_dt_s), for the episode's noise seed (uint32) and obs_noise_scale."""
    counter = jnp.asarray(tick).astype(jnp.uint32) * jnp.uint32(NUM_INPUTS) + jnp.arange(NUM_INPUTS, dtype=jnp.uint32)
    z = gauss(jnp.asarray(seed).astype(jnp.uint32), counter)
    return z * jnp.asarray(INPUT_NOISE_STD, jnp.float32) * jnp.asarray(scale, jnp.float32)
