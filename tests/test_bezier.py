"""Bezier polynomials, Eq. (2): worked values, endpoints, end derivatives."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hzd_mjx.hzd.bezier import DEGREE, bezier, bezier_derivative


def test_linear_coefficients_give_a_straight_line():
    # alpha[k] = k reproduces y = M tau exactly (linear precision of the Bernstein basis).
    alpha = jnp.arange(6.0)
    for tau in (0.0, 0.3, 0.5, 1.0):
        assert float(bezier(alpha, tau)) == pytest.approx(5.0 * tau, abs=1e-6)
        assert float(bezier_derivative(alpha, tau)) == pytest.approx(5.0, abs=1e-5)


def test_worked_value_at_mid_phase():
    alpha = jnp.array([1.0, 0.0, 0.0, 0.0, 0.0, 2.0])
    # b_0(0.5) = b_5(0.5) = 1/32.
    assert float(bezier(alpha, 0.5)) == pytest.approx(3.0 / 32.0, abs=1e-7)
    alpha = jnp.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    # b_2(0.25) = 10 * 0.25^2 * 0.75^3.
    assert float(bezier(alpha, 0.25)) == pytest.approx(10 * 0.25**2 * 0.75**3, rel=1e-6)


def test_endpoints_and_end_derivatives():
    alpha = jax.random.normal(jax.random.key(0), (8, 6))
    np.testing.assert_allclose(bezier(alpha, 0.0), alpha[:, 0], atol=1e-6)
    np.testing.assert_allclose(bezier(alpha, 1.0), alpha[:, 5], atol=1e-6)
    assert DEGREE == 5
    np.testing.assert_allclose(bezier_derivative(alpha, 0.0), 5.0 * (alpha[:, 1] - alpha[:, 0]), atol=1e-5)
    np.testing.assert_allclose(bezier_derivative(alpha, 1.0), 5.0 * (alpha[:, 5] - alpha[:, 4]), atol=1e-5)


def test_derivative_matches_finite_difference_and_explicit_sum():
    alpha = jax.random.normal(jax.random.key(1), (3, 6)).astype(jnp.float32)
    tau, h = 0.37, 1e-3
    fd = (bezier(alpha, tau + h) - bezier(alpha, tau - h)) / (2 * h)
    np.testing.assert_allclose(bezier_derivative(alpha, tau), fd, rtol=2e-3, atol=2e-3)
    explicit = sum(np.asarray(alpha[:, k]) * math.comb(5, k) * tau**k * (1 - tau) ** (5 - k) for k in range(6))
    np.testing.assert_allclose(bezier(alpha, tau), explicit, rtol=1e-5, atol=1e-6)


def test_curve_stays_inside_its_coefficients():
    # The basis is a partition of unity with non-negative weights, which Eq. (10) relies on.
    alpha = jax.random.uniform(jax.random.key(2), (16, 6), minval=-1.0, maxval=2.0)
    values = jax.vmap(lambda t: bezier(alpha, t))(jnp.linspace(0.0, 1.0, 101))
    assert np.all(values >= alpha.min(axis=1) - 1e-6)
    assert np.all(values <= alpha.max(axis=1) + 1e-6)
    np.testing.assert_allclose(bezier(jnp.ones(6), jnp.linspace(0, 1, 7)), 1.0, atol=1e-6)
