"""The policy network (paper Section III-B): 12 normalised inputs -> 4 x 32 ReLU -> 45 sigmoid outputs.

ES optimises one flat parameter vector theta (5069 float32 numbers with the default sizes);
`Policy.unravel` turns it back into flax's parameter tree.

Inputs, in order (`INPUT_NAMES`): desired vx, vy; step-averaged vx, vy; step-averaged velocity errors
ex, ey (actual - desired); pelvis roll, pitch, yaw; roll, pitch, yaw rates. Velocities are in the
heading frame. `normalise` maps each to [-0.5, 0.5] with PolicyConfig's ranges. The outputs are
decoded by `hzd.params.decode`.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from hzd_mjx.config import PolicyConfig
from hzd_mjx.hzd.params import NUM_OUTPUTS

INPUT_NAMES = (
    "command_vx", "command_vy", "avg_vx", "avg_vy", "avg_error_vx", "avg_error_vy",
    "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate",
)
NUM_INPUTS = len(INPUT_NAMES)  # 12
# Each input's sign under the robot's mirror in its sagittal plane (y -> -y): lateral velocities, roll and
# yaw and their rates flip; forward velocities, pitch and its rate do not (`PolicyConfig.mirror_observation`).
MIRROR_SIGNS = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0, -1.0])
# The standard deviation of each raw input's observation noise at `env.randomize.obs_noise_scale` 1 (`task.noise`),
# at the levels of Cassie's sensors: pelvis roll and pitch 0.01 rad and yaw 0.02 rad (the VectorNav VN-100 IMU's
# attitude: 0.5 deg static, 1 deg dynamic; heading 2 deg), angular rates 0.05 rad/s (the gyros' white noise at
# 1 kHz, about 0.002 rad/s, plus the pelvis' vibration at impacts and bias), velocities 0.05 m/s (estimated from
# the leg encoders' kinematics and the IMU); the commands are exact (0).
INPUT_NOISE_STD = np.array([0.0, 0.0, 0.05, 0.05, 0.05, 0.05, 0.01, 0.01, 0.02, 0.05, 0.05, 0.05])
# The PolicyConfig range that normalises each input.
_INPUT_RANGE_FIELDS = (
    "vx_range_mps", "vy_range_mps", "vx_range_mps", "vy_range_mps", "error_vx_range_mps", "error_vy_range_mps",
    "roll_range_rad", "pitch_range_rad", "yaw_range_rad", "roll_rate_range_radps", "pitch_rate_range_radps",
    "yaw_rate_range_radps",
)


def count_params(hidden_sizes: tuple[int, ...], num_inputs: int = NUM_INPUTS, num_outputs: int = NUM_OUTPUTS) -> int:
    """Weights and biases of the dense network: 5069 for (32, 32, 32, 32)."""
    sizes = (num_inputs, *hidden_sizes, num_outputs)
    return sum(n_in * n_out + n_out for n_in, n_out in zip(sizes[:-1], sizes[1:]))


NUM_PARAMS = count_params(PolicyConfig().hidden_sizes)  # with the default sizes


def input_ranges(cfg: PolicyConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (12,), of the inputs in INPUT_NAMES order."""
    ranges = np.array([getattr(cfg, name) for name in _INPUT_RANGE_FIELDS], dtype=np.float64)
    return ranges[:, 0], ranges[:, 1]


def normalise(cfg: PolicyConfig, raw: jax.Array) -> jax.Array:
    """Raw inputs (12,) in physical units -> (x - low) / (high - low) - 0.5, clipped to [-0.5, 0.5]."""
    low, high = input_ranges(cfg)
    scaled = (raw - jnp.asarray(low, raw.dtype)) / jnp.asarray(high - low, raw.dtype) - 0.5
    return jnp.clip(scaled, -0.5, 0.5)


class MLP(nn.Module):
    """Dense ReLU layers, sigmoid output."""

    hidden_sizes: tuple[int, ...]
    num_outputs: int
    final_layer_scale: float

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden_sizes:
            x = nn.relu(nn.Dense(size, kernel_init=nn.initializers.lecun_normal(), bias_init=nn.initializers.zeros)(x))
        final_init = nn.initializers.variance_scaling(self.final_layer_scale**2, "fan_in", "truncated_normal")
        return nn.sigmoid(nn.Dense(self.num_outputs, kernel_init=final_init, bias_init=nn.initializers.zeros)(x))


@dataclasses.dataclass(frozen=True)
class Policy:
    """The network with its flat-parameter interface. Static (hashable): close over it in jitted code."""

    cfg: PolicyConfig
    module: MLP
    num_params: int
    unravel: Callable[[jax.Array], dict]  # flat (num_params,) -> flax parameter tree
    num_inputs: int = NUM_INPUTS
    num_outputs: int = NUM_OUTPUTS

    def init(self, key: jax.Array) -> jax.Array:
        """A flat (num_params,) float32 starting point: lecun-normal weights, zero biases, a final
        layer scaled by cfg.final_layer_scale so every output starts near 0.5 (mid-bounds)."""
        flat, _ = ravel_pytree(self.module.init(key, jnp.zeros((self.num_inputs,), jnp.float32)))
        return flat

    def noise_scale(self, output_bias_scale: float) -> np.ndarray:
        """(num_params,) float32: 1 for every parameter, output_bias_scale for the final layer's biases
        (the ES noise multiplier of `ESConfig.output_bias_sigma_scale`)."""
        tree = jax.tree.map(np.ones_like, self.unravel(np.zeros(self.num_params, np.float32)))
        last = f"Dense_{len(self.cfg.hidden_sizes)}"
        tree["params"][last]["bias"] = np.full_like(tree["params"][last]["bias"], output_bias_scale)
        return np.asarray(ravel_pytree(tree)[0], np.float32)

    def apply(self, theta: jax.Array, obs: jax.Array) -> jax.Array:
        """theta (num_params,), normalised inputs obs (12,) -> outputs (45,) in (0, 1)."""
        if theta.shape != (self.num_params,):
            raise ValueError(f"policy: expected theta of shape ({self.num_params},), got {theta.shape}")
        if obs.shape[-1:] != (self.num_inputs,):
            raise ValueError(f"policy: expected {self.num_inputs} inputs, got shape {obs.shape}")
        return self.module.apply(self.unravel(theta), obs)


def dense_layers(tree: dict) -> list[dict]:
    """The Dense layers of a parameter tree from `Policy.unravel`, input layer first (Dense_0, Dense_1, ...)."""
    layers = tree["params"]
    return [layers[name] for name in sorted(layers, key=lambda name: int(name.rsplit("_", 1)[1]))]


def make_policy(cfg: PolicyConfig) -> Policy:
    """Builds the network for `cfg` (shapes only; no parameters are kept)."""
    cfg.check()
    module = MLP(hidden_sizes=tuple(cfg.hidden_sizes), num_outputs=NUM_OUTPUTS, final_layer_scale=cfg.final_layer_scale)
    shapes = jax.eval_shape(module.init, jax.random.key(0), jax.ShapeDtypeStruct((NUM_INPUTS,), jnp.float32))
    zeros = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), shapes)
    flat, unravel = ravel_pytree(zeros)
    if flat.shape[0] != count_params(tuple(cfg.hidden_sizes)):
        raise RuntimeError("policy: flax parameter count disagrees with count_params")
    return Policy(cfg=cfg, module=module, num_params=int(flat.shape[0]), unravel=unravel)
