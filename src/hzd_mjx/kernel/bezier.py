"""`hzd/bezier.py` compiled: Eq. (2) and its tau-derivative for degree `hzd.bezier.DEGREE` curves.

The Bernstein basis is built from two power tables, tau**k and (1 - tau)**k, k = 0..M (`powers`), that all
curves of a tick share; 0**0 = 1 as in the JAX basis.
"""

from __future__ import annotations

import numba

from hzd_mjx.hzd.bezier import BINOMIALS, DEGREE, DERIVATIVE_BINOMIALS, NUM_COEFFS

_M = float(DEGREE)


@numba.njit(cache=True, inline="always")
def powers(tau, tau_powers, rest_powers):
    """tau**k into tau_powers (M + 1,) and (1 - tau)**k into rest_powers (M + 1,), k = 0..M."""
    tau_powers[0], rest_powers[0] = 1.0, 1.0
    for k in range(1, NUM_COEFFS):
        tau_powers[k], rest_powers[k] = tau_powers[k - 1] * tau, rest_powers[k - 1] * (1.0 - tau)


@numba.njit(cache=True, inline="always")
def bezier(alpha, r, tau_powers, rest_powers):
    """Eq. (2): curve r's value at tau, from the coefficients alpha (n (M + 1),: n curves', row-major) and
    tau's `powers`."""
    value = 0.0
    for k in range(NUM_COEFFS):
        value += alpha[NUM_COEFFS * r + k] * (BINOMIALS[k] * tau_powers[k] * rest_powers[DEGREE - k])
    return value


@numba.njit(cache=True, inline="always")
def bezier_derivative(alpha, r, tau_powers, rest_powers):
    """d/dtau of Eq. (2) for curve r: the degree M - 1 curve with coefficients M (alpha[k + 1] - alpha[k])."""
    rate = 0.0
    for k in range(DEGREE):
        a0, a1 = alpha[NUM_COEFFS * r + k], alpha[NUM_COEFFS * r + k + 1]
        rate += (_M * (a1 - a0)) * (DERIVATIVE_BINOMIALS[k] * tau_powers[k] * rest_powers[DEGREE - 1 - k])
    return rate


@numba.njit(cache=True, inline="always")
def curves(alpha, t_step, tau_powers, rest_powers, value_out, rate_out):
    """Every curve of alpha (n (M + 1),: n curves' coefficients, row-major) at tau: values (n,) and time
    derivatives (n,) = d/dtau / t_step."""
    for r in range(value_out.shape[0]):
        value_out[r] = bezier(alpha, r, tau_powers, rest_powers)
        rate_out[r] = bezier_derivative(alpha, r, tau_powers, rest_powers) / t_step
