"""Physics backends: 'native' (the numba kernel between MuJoCo's steps, CPU) and 'mjx' (MJX, jitted, for GPUs).

Both evaluate a batch of policy parameter vectors with given reset keys and return per-rollout return,
length and per-term rewards (`task.core.RolloutResult`), running the same task code.
"""

from __future__ import annotations

from hzd_mjx.config import Config


def resolve_backend(name: str) -> str:
    """'auto' -> 'mjx' when JAX's default device is a GPU/TPU, else 'native'."""
    if name != "auto":
        return name
    import jax

    return "mjx" if jax.default_backend() in ("gpu", "cuda", "rocm", "tpu") else "native"


def make_backend(config: Config, name: str = "auto", num_envs: int | None = None, model=None):
    """The backend named (after resolving 'auto'): on native the numba kernel (`NativeBackend`; the JAX
    reference, `native_reference.ReferenceBackend`, is built directly by its users); num_envs is the native
    batch size (default: the population)."""
    name = resolve_backend(name)
    if name == "native":
        from hzd_mjx.backends.native import NativeBackend

        return NativeBackend(config, num_envs or config.es.population_size, config.train.num_threads, model)
    if name == "mjx":
        from hzd_mjx.backends.mjx import MjxBackend

        return MjxBackend(config, model)
    raise ValueError(f"unknown backend {name!r}: expected auto, native or mjx")
