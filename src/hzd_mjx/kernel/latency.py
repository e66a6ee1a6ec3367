"""`task/latency.py` compiled: the control history and which ticks' controls a tick's physics steps apply."""

from __future__ import annotations

import numba

from hzd_mjx.config import MAX_LATENCY_TICKS
from hzd_mjx.task.latency import HISTORY  # noqa: F401 (rows of a history)


@numba.njit(cache=True, inline="always")
def split(latency_steps, substeps):
    """`latency.split`: (q, r) of d = latency_steps clamped to [0, MAX_LATENCY_TICKS substeps] = q substeps + r."""
    d = min(max(latency_steps, 0), MAX_LATENCY_TICKS * substeps)
    return d // substeps, d % substeps


@numba.njit(cache=True, inline="always")
def record(servo_ids, ctrl, history):
    """`latency.record`: the servo controls in ctrl (at servo_ids (3, 10)) into row 0 of history (HISTORY, 3, 10),
    the older rows moved down one."""
    for j in range(history.shape[0] - 1, 0, -1):
        history[j] = history[j - 1]
    for r in range(servo_ids.shape[0]):
        for k in range(servo_ids.shape[1]):
            history[0, r, k] = ctrl[servo_ids[r, k]]


@numba.njit(cache=True, inline="always")
def apply(servo_ids, history, back, ctrl):
    """The controls of `back` ticks ago (history's row back) into ctrl's servos."""
    for r in range(servo_ids.shape[0]):
        for k in range(servo_ids.shape[1]):
            ctrl[servo_ids[r, k]] = history[back, r, k]
