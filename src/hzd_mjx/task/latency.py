"""Control latency (`env.randomize.latency_s`): the servo controls computed at a tick reach the actuators d physics
steps later (d: the episode's latency_steps, latency_s / physics_dt_s rounded); until then the previous controls
stay applied. The push force is not delayed.

With S physics steps per tick and d = q S + r (0 <= r < S), tick k's physics steps apply the controls of tick
k - q - 1 for their first r steps and those of tick k - q for the other S - r: d = 0 applies the tick's own controls
at once (no latency), d = S one tick late. d is at most MAX_LATENCY_TICKS S (the config check; longer is clamped),
so a backend keeps the controls of the last MAX_LATENCY_TICKS + 1 ticks (`record`); before the first tick they
are zero (the reset's). The MJX backend and the native backend's compiled rollouts apply it; the numba twin is
`kernel.latency`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hzd_mjx.config import MAX_LATENCY_TICKS

HISTORY = MAX_LATENCY_TICKS + 1  # ticks of controls kept: this tick's and MAX_LATENCY_TICKS before


def split(latency_steps: jax.Array, substeps: int) -> tuple[jax.Array, jax.Array]:
    """(q, r) of d = latency_steps (clamped to [0, MAX_LATENCY_TICKS substeps]) = q substeps + r: the tick's last
    substeps - r physics steps apply the controls of q ticks ago, its first r those of q + 1 ticks ago."""
    d = jnp.clip(jnp.asarray(latency_steps, jnp.int32), 0, MAX_LATENCY_TICKS * substeps)
    return d // substeps, d % substeps


def record(history: jax.Array, servo: jax.Array) -> jax.Array:
    """The history (HISTORY, 3, 10) with this tick's servo controls (3, 10) in row 0: row j holds the controls of
    j ticks ago."""
    return jnp.concatenate([servo[None].astype(history.dtype), history[:-1]])


def applied(history: jax.Array, latency_steps: jax.Array, substeps: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(early, late, r): the controls (3, 10) of a tick's first r physics steps and of its other substeps - r, from
    the history `record` returned at this tick."""
    q, r = split(latency_steps, substeps)
    return history[jnp.minimum(q + 1, HISTORY - 1)], history[q], r
