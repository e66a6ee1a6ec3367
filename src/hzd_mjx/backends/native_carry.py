"""The numba kernel's packed state (`kernel.state`) from and to the JAX task's structs, once per rollout:
`native_kernel` re-exports both functions."""

from __future__ import annotations

import dataclasses

import numpy as np

from hzd_mjx.hzd.controller import ControllerState
from hzd_mjx.kernel.state import FLOAT, INT, F, I
from hzd_mjx.task import core

_CONTROLLER_FIELDS = frozenset(f.name for f in dataclasses.fields(ControllerState))


def pack_carry(carry: core.Carry) -> tuple[np.ndarray, np.ndarray]:
    """A batched `core.Carry` -> (float state (N, FLOAT.size) float64, int state (N, INT.size) int64)."""
    n = np.asarray(carry.alive).shape[0]
    fs, ist = np.zeros((n, FLOAT.size)), np.zeros((n, INT.size), np.int64)
    for rows, table, dtype in ((fs, FLOAT, np.float64), (ist, INT, np.int64)):
        for name, size in table.fields:
            owner = carry.controller if name in _CONTROLLER_FIELDS else carry
            rows[:, table[name]] = np.asarray(getattr(owner, name)).astype(dtype).reshape(n, size)
    return fs, ist


def unpack_result(fs: np.ndarray, ist: np.ndarray, substeps: int) -> core.RolloutResult:
    """`core.Task.result` of the packed state, as NumPy arrays."""
    diverged = ist[:, I.diverged].astype(bool)
    num_ticks = ist[:, I.num_ticks].astype(np.int32)
    ticks = np.maximum(num_ticks, 1).astype(np.float32)
    return core.RolloutResult(
        total_return=np.where(diverged, core.WORST_RETURN, fs[:, F.total]).astype(np.float32),
        length_steps=(num_ticks * substeps).astype(np.int32),
        terms=(fs[:, FLOAT["terms"]] / ticks[:, None]).astype(np.float32),
        diverged=diverged,
    )
