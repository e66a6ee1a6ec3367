"""`hzd/policy.py` compiled: input normalisation and the MLP (ReLU layers, sigmoid outputs) on the flat
parameter vector theta, in float32 as flax computes it."""

from __future__ import annotations

import math

import numba
import numpy as np

from hzd_mjx.hzd.policy import Policy, dense_layers
from hzd_mjx.kernel.util import clip

MAX_WIDTH = 64  # units of the widest layer the activations hold (Config.check enforces it)


def layer_offsets(policy: Policy) -> tuple[np.ndarray, np.ndarray]:
    """Where each Dense layer's bias and kernel start in the flat parameter vector (`policy.unravel`)."""
    layers = dense_layers(policy.unravel(np.arange(policy.num_params, dtype=np.float64)))
    bias = np.array([int(layer["bias"][0]) for layer in layers], np.int64)
    kernel = np.array([int(layer["kernel"][0, 0]) for layer in layers], np.int64)
    for i, (layer, k) in enumerate(zip(layers, kernel)):  # row-major and contiguous, as `apply` reads them
        expected = k + np.arange(layer["kernel"].size).reshape(layer["kernel"].shape)
        if not np.array_equal(np.asarray(layer["kernel"], np.int64), expected):
            raise RuntimeError(f"native numba tick: layer Dense_{i}'s kernel is not row-major in the flat parameters")
    return bias, kernel


@numba.njit(cache=True, inline="always")
def normalise(raw, low, span):
    """Raw inputs (12,) -> clip((raw - low) / span - 0.5, -0.5, 0.5), in place; span = high - low."""
    for k in range(raw.shape[0]):
        raw[k] = clip((raw[k] - low[k]) / span[k] - 0.5, -0.5, 0.5)


@numba.njit(cache=True)
def apply(theta, obs, out, layer_sizes, bias_offset, kernel_offset):
    """The network: theta (P,) float32, obs (n_in,) float64 -> out (n_out,) float64 in (0, 1).

    layer_sizes (num_layers + 1,), bias_offset and kernel_offset (num_layers,): `layer_offsets`; each layer
    at most MAX_WIDTH units."""
    x = np.zeros(MAX_WIDTH, np.float32)
    y = np.zeros(MAX_WIDTH, np.float32)
    num_layers = layer_sizes.shape[0] - 1
    for i in range(layer_sizes[0]):
        x[i] = np.float32(obs[i])
    for layer in range(num_layers):
        n_in, n_out = layer_sizes[layer], layer_sizes[layer + 1]
        b0, k0 = bias_offset[layer], kernel_offset[layer]
        y[:n_out] = theta[b0:b0 + n_out]
        for i in range(n_in):
            xi = x[i]
            weights = theta[k0 + i * n_out:k0 + (i + 1) * n_out]
            for j in range(n_out):
                y[j] += xi * weights[j]
        if layer < num_layers - 1:
            for j in range(n_out):
                x[j] = max(y[j], np.float32(0.0))
        else:
            for j in range(n_out):
                out[j] = 1.0 / (1.0 + math.exp(-float(y[j])))
