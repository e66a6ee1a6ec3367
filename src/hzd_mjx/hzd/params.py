"""The controller's parameters as the policy sets them: the 45 outputs decoded into bounds (Eqs. 9, 10).

Output layout (sigmoid values in (0, 1)):
    [0:32]  free Bezier coefficients alpha[1..4] of the 8 role joints (role-major: 4 per role, in
            `symmetry.ROLE_NAMES` order), right-stance role coordinates;
    [32:37] Kd per leg motor joint (hip roll, hip yaw, hip pitch, knee, foot), shared by both legs;
    [37:41] K_fp = [Kpx, Kdx, Kpy, Kdy]  (Eq. 9);
    [41:45] K_t = [Kp_roll, Kd_roll, Kp_pitch, Kd_pitch]  (Eq. 9).
Each value s maps affinely to low + s (high - low) of its ControllerConfig interval; Eq. (10) then
holds for the free coefficients, which lie inside the joints' ranges.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hzd_mjx.config import ControllerConfig
from hzd_mjx.hzd import symmetry

NUM_FREE_COEFFS = 4  # alpha[1..4]; alpha[0] from the step-start posture, alpha[5] by impact invariance
NUM_ALPHA_OUTPUTS = symmetry.NUM_ROLE * NUM_FREE_COEFFS  # 32
NUM_KD, NUM_KFP, NUM_KT = symmetry.NUM_LEG_MOTORS, 4, 4
NUM_OUTPUTS = NUM_ALPHA_OUTPUTS + NUM_KD + NUM_KFP + NUM_KT  # 45
# Where each part lies in the outputs (the layout above).
ALPHA_FREE = slice(0, NUM_ALPHA_OUTPUTS)
KD = slice(ALPHA_FREE.stop, ALPHA_FREE.stop + NUM_KD)
KFP = slice(KD.stop, KD.stop + NUM_KFP)
KT = slice(KFP.stop, KFP.stop + NUM_KT)


@struct.dataclass
class ControllerParams:
    """One set of the policy's decoded outputs."""

    alpha_free: jax.Array  # (8, 4) rad, alpha[1..4] per role joint, right-stance role coordinates
    kd: jax.Array  # (5,) N m s / rad, per leg motor joint
    kfp: jax.Array  # (4,) [Kpx, Kdx, Kpy, Kdy], rad per m/s
    kt: jax.Array  # (4,) [Kp_roll N m/rad, Kd_roll N m s/rad, Kp_pitch N m/rad, Kd_pitch N m s/rad]


def output_bounds(cfg: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), each (45,), of every output in the layout above."""
    alpha = np.repeat(np.asarray(cfg.alpha_bounds_rad, dtype=np.float64), NUM_FREE_COEFFS, axis=0)
    bounds = np.concatenate([alpha, np.asarray(cfg.kd_bounds), np.asarray(cfg.kfp_bounds), np.asarray(cfg.kt_bounds)])
    if bounds.shape != (NUM_OUTPUTS, 2):
        raise ValueError(f"controller bounds give {bounds.shape[0]} outputs, expected {NUM_OUTPUTS}; run cfg.check()")
    return bounds[:, 0], bounds[:, 1]


def decode(outputs: jax.Array, cfg: ControllerConfig) -> ControllerParams:
    """Policy outputs (45,) in (0, 1) -> ControllerParams, each value scaled into its bounds."""
    if outputs.shape[-1:] != (NUM_OUTPUTS,):
        raise ValueError(f"decode: expected {NUM_OUTPUTS} policy outputs, got shape {outputs.shape}")
    low, high = output_bounds(cfg)
    low, high = jnp.asarray(low, outputs.dtype), jnp.asarray(high, outputs.dtype)
    values = low + outputs * (high - low)
    return ControllerParams(
        alpha_free=values[..., ALPHA_FREE].reshape(*values.shape[:-1], symmetry.NUM_ROLE, NUM_FREE_COEFFS),
        kd=values[..., KD],
        kfp=values[..., KFP],
        kt=values[..., KT],
    )
