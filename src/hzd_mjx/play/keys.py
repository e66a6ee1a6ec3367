"""The keyboard of `python -m hzd_mjx.play`: key names, MuJoCo viewer key codes, and `apply_key`.

Keys change a small frozen `KeyState` (the commanded velocity and yaw rate, a pending push, a reset request) through the
pure function `apply_key`; the play loop (`play.session`) hands the state's command and push to the
controller's episode arrays. The push keys are the keypad's arrows and the digits 6 to 9, which MuJoCo's
viewer does not use (its single-letter shortcuts toggle rendering flags, the digits 0 to 5 geom groups).
"""

from __future__ import annotations

import dataclasses

VELOCITY_STEP_MPS = 0.1  # one key press changes vx or vy by this much
YAW_RATE_STEP_RADPS = 0.1  # one turn key press changes the yaw rate by this much
YAW_RATE_RANGE_RADPS = (-0.5, 0.5)  # the turn keys' range, rad/s
PUSH_FORCE_N = 40.0
PUSH_DURATION_S = 0.1

# Key name -> what it does. Velocity keys: (axis, sign); push keys: world-frame force direction.
VELOCITY_KEYS: dict[str, tuple[int, float]] = {
    "up": (0, 1.0), "w": (0, 1.0), "down": (0, -1.0), "s": (0, -1.0),
    "left": (1, 1.0), "a": (1, 1.0), "right": (1, -1.0), "d": (1, -1.0),
}
# Turn keys: the yaw rate's sign, + counter-clockwise seen from above (Q turns left, E right).
TURN_KEYS: dict[str, float] = {"q": 1.0, "e": -1.0}
PUSH_KEYS: dict[str, tuple[float, float, float]] = {
    "kp8": (1.0, 0.0, 0.0), "8": (1.0, 0.0, 0.0),  # forward (+x)
    "kp2": (-1.0, 0.0, 0.0), "7": (-1.0, 0.0, 0.0),  # backward (-x)
    "kp4": (0.0, 1.0, 0.0), "6": (0.0, 1.0, 0.0),  # left (+y)
    "kp6": (0.0, -1.0, 0.0), "9": (0.0, -1.0, 0.0),  # right (-y)
}
STOP_KEY, RESET_KEY = "space", "r"
KEY_NAMES: tuple[str, ...] = (*VELOCITY_KEYS, *TURN_KEYS, *PUSH_KEYS, STOP_KEY, RESET_KEY)

# GLFW key codes (what `mujoco.viewer.launch_passive`'s key_callback receives) -> key names.
_GLFW_NAMED = {32: "space", 262: "right", 263: "left", 264: "down", 265: "up",
               322: "kp2", 324: "kp4", 326: "kp6", 328: "kp8"}


def key_name(code: int) -> str | None:
    """The key name of a GLFW key code (letters arrive as upper-case ASCII), or None for a key play ignores."""
    if code in _GLFW_NAMED:
        return _GLFW_NAMED[code]
    name = chr(code).lower() if 0 < code < 128 else None
    return name if name in KEY_NAMES else None


@dataclasses.dataclass(frozen=True)
class KeyState:
    """What the keyboard asks of the robot."""

    vx: float = 0.0  # commanded forward velocity, m/s (heading frame)
    vy: float = 0.0  # commanded lateral velocity, m/s (heading frame, + left)
    yaw_rate: float = 0.0  # commanded yaw rate, rad/s (+ counter-clockwise seen from above)
    vx_range: tuple[float, float] = (-0.5, 1.0)  # the trained command ranges (config.env.command_*_range)
    vy_range: tuple[float, float] = (-0.3, 0.3)
    yaw_rate_range: tuple[float, float] = YAW_RATE_RANGE_RADPS
    push_N: tuple[float, float, float] | None = None  # a push to start at the next tick (world frame)
    reset: bool = False  # put the robot back at its start at the next tick


def _clamp(value: float, bounds: tuple[float, float]) -> float:
    # Rounded to the step's grid so that repeated presses land on 0.1, 0.2, ... exactly.
    return min(max(round(value, 6), bounds[0]), bounds[1])


def apply_key(key: str, state: KeyState) -> KeyState:
    """The state after one press of `key` (a name in KEY_NAMES; other names leave the state as it is).

    Velocity keys move vx or vy by VELOCITY_STEP_MPS within the trained ranges, turn keys the yaw rate by
    YAW_RATE_STEP_RADPS within yaw_rate_range; space commands (0, 0, 0) (clamped into the ranges); push keys set
    a pending PUSH_FORCE_N push in their direction; "r" requests a reset.
    """
    if key in VELOCITY_KEYS:
        axis, sign = VELOCITY_KEYS[key]
        if axis == 0:
            return dataclasses.replace(state, vx=_clamp(state.vx + sign * VELOCITY_STEP_MPS, state.vx_range))
        return dataclasses.replace(state, vy=_clamp(state.vy + sign * VELOCITY_STEP_MPS, state.vy_range))
    if key in TURN_KEYS:
        yaw_rate = state.yaw_rate + TURN_KEYS[key] * YAW_RATE_STEP_RADPS
        return dataclasses.replace(state, yaw_rate=_clamp(yaw_rate, state.yaw_rate_range))
    if key == STOP_KEY:
        return dataclasses.replace(state, vx=_clamp(0.0, state.vx_range), vy=_clamp(0.0, state.vy_range),
                                   yaw_rate=_clamp(0.0, state.yaw_rate_range))
    if key in PUSH_KEYS:
        return dataclasses.replace(state, push_N=tuple(PUSH_FORCE_N * c for c in PUSH_KEYS[key]))
    if key == RESET_KEY:
        return dataclasses.replace(state, reset=True)
    return state
