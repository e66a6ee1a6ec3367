"""The one converter between the JAX structs and the numba kernel's rows (`kernel.state.FLOAT`, `INT`).

Every field of the float and int rows carries the name of a field of `hzd.controller.ControllerState` or of
`task.core.Carry` (the rollout's totals), with that field's size: the owner of each row field is read from
the structs' field lists, never listed here. The native backend packs a batched `Carry` (`pack_carry`) and
reads a rollout's result (`unpack_result`); the export packs and reads one robot's `ControllerState`
(`pack_controller`, `controller_values`); the section map reads the controller's continuous memory
(`MEMORY_FIELDS`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hzd_mjx.hzd.controller import ControllerState
from hzd_mjx.kernel.state import FLOAT, INT, F, Fields, I
from hzd_mjx.task import core

_CONTROLLER_FIELDS = frozenset(f.name for f in dataclasses.fields(ControllerState))
_CARRY_FIELDS = frozenset(f.name for f in dataclasses.fields(core.Carry))
_ROWS: tuple[tuple[Fields, Any], ...] = ((FLOAT, np.float64), (INT, np.int64))

# (row, name) of every controller field, in row order; the others are the Carry's.
CONTROLLER_ROW_FIELDS: tuple[tuple[Fields, str], ...] = tuple(
    (table, name) for table, _ in _ROWS for name, _ in table.fields if name in _CONTROLLER_FIELDS)
# The controller's continuous memory: its float fields but the step clock, the count of summed ticks and the
# turning's commanded heading and step turn (the heading is the command's, as the section's yaw is free).
MEMORY_FIELDS: tuple[str, ...] = tuple(name for table, name in CONTROLLER_ROW_FIELDS if table is FLOAT and name not in (
    "step_start_time_s", "num_samples", "heading_d", "turn_delta"))


def _check_owners() -> None:
    for table, _ in _ROWS:
        for name, _ in table.fields:
            if name not in _CONTROLLER_FIELDS and name not in _CARRY_FIELDS:
                raise TypeError(f"kernel.state: row field {name!r} is no field of ControllerState or Carry")


_check_owners()


def _pack(num: int, controller: Any, carry: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Rows of num robots from a ControllerState (and a Carry: None leaves its fields zero)."""
    fs, ist = np.zeros((num, FLOAT.size)), np.zeros((num, INT.size), np.int64)
    for rows, (table, dtype) in zip((fs, ist), _ROWS):
        for name, size in table.fields:
            owner = controller if name in _CONTROLLER_FIELDS else carry
            if owner is not None:
                rows[:, table[name]] = np.asarray(getattr(owner, name)).astype(dtype).reshape(num, size)
    return fs, ist


def pack_carry(carry: core.Carry) -> tuple[np.ndarray, np.ndarray]:
    """A batched `core.Carry` -> (float rows (N, FLOAT.size) float64, int rows (N, INT.size) int64)."""
    return _pack(np.asarray(carry.alive).shape[0], carry.controller, carry)


def pack_controller(controller_state: ControllerState) -> tuple[np.ndarray, np.ndarray]:
    """One robot's `ControllerState` (JAX or NumPy leaves) -> (float row (FLOAT.size,), int row (INT.size,)),
    alive; the rollout totals zero."""
    fs, ist = _pack(1, controller_state)
    ist[0, I.alive] = 1
    return fs[0], ist[0]


def controller_values(row: np.ndarray, ist: np.ndarray) -> dict[str, Any]:
    """One robot's rows -> {ControllerState field: value} of every field the rows hold (not `params`): arrays
    (copies) for vector fields, Python numbers for scalars, a bool for mid_captured."""
    values = {}
    for table, name in CONTROLLER_ROW_FIELDS:
        value = (row if table is FLOAT else ist)[table[name]]
        values[name] = value.copy() if value.size > 1 else value[0].item()
    values["mid_captured"] = bool(values["mid_captured"])
    return values


def unpack_result(fs: np.ndarray, ist: np.ndarray, substeps: int) -> core.RolloutResult:
    """`core.Task.result` of the packed rows (N, ...), as NumPy arrays."""
    diverged = ist[:, I.diverged].astype(bool)
    num_ticks = ist[:, I.num_ticks].astype(np.int32)
    ticks = np.maximum(num_ticks, 1).astype(np.float32)
    return core.RolloutResult(
        total_return=np.where(diverged, core.WORST_RETURN, fs[:, F.total]).astype(np.float32),
        length_steps=(num_ticks * substeps).astype(np.int32),
        terms=(fs[:, FLOAT["terms"]] / ticks[:, None]).astype(np.float32),
        diverged=diverged,
    )
