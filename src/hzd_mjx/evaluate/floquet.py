"""Poincare analysis of a periodic gait: Floquet multipliers of a step-to-step return map.

The return map P sends the reduced state at one crossing of the Poincare section (for the walking
gait: tau = 0, the start of a step) to the state at the next crossing. At a fixed point x* = P(x*)
the eigenvalues of the Jacobian DP(x*) are the Floquet multipliers; all of magnitude < 1 means the
periodic orbit is locally exponentially stable. The Jacobian is taken by central differences, so
the map may be any black box (a MuJoCo simulation of one step, say).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

ReturnMap = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class FloquetResult:
    multipliers: np.ndarray  # (n,) complex, sorted by decreasing magnitude
    jacobian: np.ndarray  # (n, n) DP(x*)
    x_star: np.ndarray  # (n,) the fixed point the Jacobian was taken at
    residual: float  # |P(x*) - x*|, infinity norm: how fixed the fixed point is

    @property
    def max_abs(self) -> float:
        return float(np.max(np.abs(self.multipliers))) if self.multipliers.size else 0.0

    @property
    def stable(self) -> bool:
        return self.max_abs < 1.0

    def to_json(self) -> dict:
        return {
            "floquet_max_abs": self.max_abs,
            "stable": self.stable,
            "multipliers": [[float(z.real), float(z.imag)] for z in self.multipliers],
            "multiplier_abs": [float(abs(z)) for z in self.multipliers],
            "fixed_point_residual": self.residual,
            "dimension": int(self.x_star.size),
        }


def _apply(return_map_fn: ReturnMap, x: np.ndarray) -> np.ndarray:
    y = np.asarray(return_map_fn(np.array(x, dtype=float)), dtype=float)
    if y.shape != x.shape:
        raise ValueError(f"return map: expected an output of shape {x.shape}, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("return map: returned a non-finite state (did the simulation fall or diverge?)")
    return y


def jacobian(return_map_fn: ReturnMap, x: np.ndarray, eps: float | np.ndarray = 1e-4, batched: bool = False) -> np.ndarray:
    """(n, n) central-difference Jacobian: column i = (P(x + eps_i e_i) - P(x - eps_i e_i)) / (2 eps_i).

    `eps` is one step for every coordinate or an (n,) array (coordinates of different scales).
    batched: return_map_fn maps a batch (m, n) -> (m, n), and all 2 n points go in one call.
    """
    x = np.asarray(x, dtype=float)
    steps = np.broadcast_to(np.asarray(eps, dtype=float), x.shape)
    if np.any(steps <= 0):
        raise ValueError(f"floquet: eps must be > 0, got {eps}")
    offsets = np.diag(steps)
    if batched:
        images = _apply(return_map_fn, np.concatenate([x + offsets, x - offsets]))
        plus, minus = images[:x.size], images[x.size:]
    else:
        plus = np.stack([_apply(return_map_fn, x + offset) for offset in offsets])
        minus = np.stack([_apply(return_map_fn, x - offset) for offset in offsets])
    return ((plus - minus) / (2.0 * steps[:, None])).T


def refine_fixed_point(return_map_fn: ReturnMap, x0: np.ndarray, num_iters: int = 50, tol: float = 1e-10) -> tuple[np.ndarray, float]:
    """Iterates x <- P(x) up to num_iters times or until |P(x) - x| < tol (converges for a stable
    orbit). Returns (x, |P(x) - x|) at the last iterate."""
    x = np.asarray(x0, dtype=float)
    y = _apply(return_map_fn, x)
    residual = float(np.max(np.abs(y - x))) if x.size else 0.0
    for _ in range(num_iters):
        if residual < tol:
            break
        x = y
        y = _apply(return_map_fn, x)
        residual = float(np.max(np.abs(y - x)))
    return x, residual


def floquet_multipliers(return_map_fn: ReturnMap, x_star: np.ndarray, eps: float | np.ndarray = 1e-4,
                        refine_iters: int = 0, batched: bool = False) -> FloquetResult:
    """Eigenvalues of the central-difference Jacobian of `return_map_fn` at `x_star` (n,).

    With refine_iters > 0 the fixed point is first improved by iterating the map. batched: the map also
    takes a batch (m, n) -> (m, n), and the Jacobian's points go in one call (`jacobian`).
    """
    x_star = np.asarray(x_star, dtype=float)
    if x_star.ndim != 1:
        raise ValueError(f"floquet: x_star must be a vector, got shape {x_star.shape}")
    x_star, residual = refine_fixed_point(return_map_fn, x_star, refine_iters)
    matrix = jacobian(return_map_fn, x_star, eps, batched)
    values = np.linalg.eigvals(matrix) if x_star.size else np.zeros(0, complex)
    order = np.argsort(-np.abs(values), kind="stable")
    return FloquetResult(values[order].astype(complex), matrix, x_star, residual)
