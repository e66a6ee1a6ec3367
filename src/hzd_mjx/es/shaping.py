"""Fitness: from episode returns to the weights of the ES gradient estimate.

Fitness is MAXIMISED everywhere in hzd_mjx. The two conversions live here and nowhere else:
  `fitness_from_returns`: episode returns (N,) or (N, E) -> fitness (N,)
  `loss_weights`: fitness (N,) -> per-member weights of the *loss* gradient estimate, i.e. the
      negated centred ranks, so that optax, which minimises, climbs the fitness.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def fitness_from_returns(returns: jax.Array) -> jax.Array:
    """Episode returns -> fitness to maximise.

    returns: (N,) one return per member, or (N, E) E episodes per member (averaged).
    Non-finite returns (a diverged simulation) become -inf: the worst possible fitness, so such a
    member gets the lowest rank instead of poisoning the update. Returns (N,) float32.
    """
    returns = jnp.asarray(returns, jnp.float32)
    if returns.ndim == 2:
        returns = jnp.mean(returns, axis=1)
    elif returns.ndim != 1:
        raise ValueError(f"fitness_from_returns: expected returns of shape (N,) or (N, E), got {returns.shape}")
    return jnp.where(jnp.isfinite(returns), returns, -jnp.inf)


def centered_ranks(fitness: jax.Array) -> jax.Array:
    """Centred ranks (Salimans et al. 2017): rank / (N - 1) - 0.5, in [-0.5, 0.5].

    fitness: (N,), N >= 2. The best member gets +0.5, the worst -0.5; the values do not depend on
    the fitness scale. NaN counts as the worst fitness; ties are broken by position (lower index
    ranks lower), so the output is always a permutation of the same N values.
    """
    fitness = jnp.asarray(fitness, jnp.float32)
    if fitness.ndim != 1 or fitness.shape[0] < 2:
        raise ValueError(f"centered_ranks: expected fitness of shape (N,) with N >= 2, got {fitness.shape}")
    fitness = jnp.where(jnp.isnan(fitness), -jnp.inf, fitness)
    ranks = jnp.argsort(jnp.argsort(fitness, stable=True), stable=True)
    return ranks.astype(jnp.float32) / (fitness.shape[0] - 1) - 0.5


def loss_weights(fitness: jax.Array) -> jax.Array:
    """The one sign flip: fitness to maximise -> weights w (N,) of the loss gradient estimate.

    The optimiser minimises the loss L = -fitness, whose gradient the ES estimates as
        g = (1 / (N sigma)) sum_i w_i eps_i,   w = -centered_ranks(fitness)
    (i.e. g = -(1 / (N sigma)) sum_i shaped_i eps_i), so optax's descent step raises the fitness.
    """
    return -centered_ranks(fitness)
