"""`hzd/params.py` compiled: the policy's outputs decoded into the controller's parameters (Eqs. 9, 10).

The decoded vector keeps the outputs' layout; `hzd.params.ALPHA_FREE`, `KD`, `KFP` and `KT` slice its parts
(`ControllerParams`' fields: alpha_free (8, 4) row-major, kd (5,), kfp (4,), kt (4,)).
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, inline="always")
def decode(outputs, low, span):
    """Policy outputs (45,) in (0, 1) -> low + outputs * span, in place. low, span (45,):
    `hzd.params.output_bounds`'s low and high - low."""
    for k in range(outputs.shape[0]):
        outputs[k] = low[k] + outputs[k] * span[k]
