"""Bezier polynomials of the virtual constraints, Eq. (2).

    y_d(tau, alpha) = sum_k alpha[k] * M! / (k! (M - k)!) * tau^k * (1 - tau)^(M - k),   M = 5,

so y_d(0) = alpha[0], y_d(1) = alpha[M], y_d'(0) = M (alpha[1] - alpha[0]) and
y_d'(1) = M (alpha[M] - alpha[M - 1]) (derivatives with respect to tau).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

DEGREE = 5  # M in Eq. (2)
NUM_COEFFS = DEGREE + 1


def binomials(degree: int) -> np.ndarray:
    """(degree + 1,) float64: the binomial coefficients degree! / (k! (degree - k)!), k = 0..degree."""
    return np.array([math.comb(degree, k) for k in range(degree + 1)], np.float64)


BINOMIALS = binomials(DEGREE)  # of Eq. (2)
DERIVATIVE_BINOMIALS = binomials(DEGREE - 1)  # of its derivative, a degree M - 1 curve


def _basis(degree: int, tau: jax.Array, dtype: jnp.dtype) -> jax.Array:
    """Bernstein basis b_k(tau), k = 0..degree, along a new last axis."""
    k = jnp.arange(degree + 1, dtype=dtype)
    binom = jnp.array(binomials(degree), dtype=dtype)
    tau = jnp.asarray(tau, dtype=dtype)[..., None]
    # tau**0 and (1-tau)**0 are 1 even at tau = 0 or 1 (jnp.power(0., 0.) == 1).
    return binom * jnp.power(tau, k) * jnp.power(1.0 - tau, degree - k)


def bezier(alpha: jax.Array, tau: jax.Array) -> jax.Array:
    """Eq. (2): value of the Bezier curves with coefficients alpha (..., M+1) at phase tau (broadcast
    against alpha's leading axes) -> (...)."""
    alpha = jnp.asarray(alpha, dtype=jnp.result_type(alpha, jnp.float32))
    degree = alpha.shape[-1] - 1
    return jnp.sum(alpha * _basis(degree, tau, alpha.dtype), axis=-1)


def bezier_derivative(alpha: jax.Array, tau: jax.Array) -> jax.Array:
    """d/dtau of Eq. (2): alpha (..., M+1), tau -> (...); a degree M-1 curve with coefficients
    M (alpha[k+1] - alpha[k]). Divide by t_step for a time derivative."""
    alpha = jnp.asarray(alpha, dtype=jnp.result_type(alpha, jnp.float32))
    degree = alpha.shape[-1] - 1
    if degree == 0:
        return jnp.zeros(alpha.shape[:-1], alpha.dtype)
    return bezier(degree * jnp.diff(alpha, axis=-1), tau)
