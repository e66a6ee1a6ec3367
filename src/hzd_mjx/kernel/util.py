"""Scalar helpers of the kernel's modules (compiled inline)."""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True, inline="always")
def clip(x: float, low: float, high: float) -> float:
    """min(max(x, low), high), as jnp.clip."""
    return min(max(x, low), high)


@numba.njit(cache=True, inline="always")
def finite_or_zero(x: float) -> float:
    """x, or 0 where it is NaN or infinite (jnp.nan_to_num with zeros)."""
    return x if math.isfinite(x) else 0.0
