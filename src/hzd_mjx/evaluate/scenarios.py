"""Evaluation scenarios (paper Section IV): what the robot is asked to do and what pushes it.

A scenario file is JSON:

    {
      "name": "my_test",                 # [A-Za-z0-9_.+-]+; outputs are named after it
      "duration_s": 20.0,                # > 0
      "commands": [                      # >= 1 entry; piecewise constant from each "t"
        {"t": 0.0, "vx": 0.5, "vy": 0.0},  # t in s (the first must be 0, then strictly
        {"t": 8.0, "vx": 1.0, "vy": 0.0,   # increasing, < duration_s); vx, vy in m/s, heading frame;
         "yaw_rate": 0.3}                  # optional yaw rate, rad/s (+ counter-clockwise from above), default 0
      ],
      "pushes": [                        # optional, default []; forces add up where they overlap
        {"t": 2.0, "duration_s": 0.1, "force_N": [25.0, 0.0, 0.0]}
      ],                                 # world frame at the pelvis; +x is the robot's initial forward
      "dt": 0.0005,                      # optional physics timestep override, s; must divide 0.001 s
      "track_last_s": 10.0               # optional: velocity tracking error over the last this many s
    }                                    # (default: duration_s - 5 s, or the whole run if shorter)

Unknown fields, missing fields, wrong types and bad values fail with `ScenarioError`, a one-line
message naming the file and the field. `load_scenario` also accepts the name of a built-in scenario:
the paper's suite (`builtin_scenarios()`, the default run), or the extended commands
(`extended_scenarios()`: turning and speeds beyond the trained range, run by name or as the group
`EXTENDED_GROUP`; in neither the default run nor the gates).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import re
from typing import Any


PAPER_PHYSICS_DT_S = 0.0005  # 2 kHz physics and PD
PAPER_CONTROL_DT_S = 0.001  # 1 kHz controller
DEFAULT_SETTLE_S = 5.0  # transient left out of the tracking error when track_last_s is not given

_NAME_RE = re.compile(r"^[A-Za-z0-9_.+\-]+$")
_TIME_TOL = 1e-9


class ScenarioError(ValueError):
    """A scenario file or value is malformed; the message names the field."""


@dataclasses.dataclass(frozen=True)
class Command:
    t: float  # s, from when this command holds
    vx: float  # m/s, heading frame
    vy: float  # m/s, heading frame
    yaw_rate: float = 0.0  # rad/s, + counter-clockwise seen from above


@dataclasses.dataclass(frozen=True)
class Push:
    t: float  # s, onset
    duration_s: float
    force_N: tuple[float, float, float]  # world frame, on the pelvis


@dataclasses.dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    commands: tuple[Command, ...]
    pushes: tuple[Push, ...] = ()
    dt: float | None = None  # physics timestep override, s
    track_last_s: float | None = None

    @property
    def tracking_window_s(self) -> float:
        """Length of the final stretch over which velocity tracking is scored."""
        if self.track_last_s is not None:
            return self.track_last_s
        return self.duration_s - DEFAULT_SETTLE_S if self.duration_s > DEFAULT_SETTLE_S else self.duration_s

    def to_dict(self) -> dict:
        """The scenario in the file format (`parse_scenario(s.to_dict()) == s`)."""
        out: dict[str, Any] = {
            "name": self.name,
            "duration_s": self.duration_s,
            "commands": [{"t": c.t, "vx": c.vx, "vy": c.vy, **({"yaw_rate": c.yaw_rate} if c.yaw_rate else {})}
                         for c in self.commands],
            "pushes": [{"t": p.t, "duration_s": p.duration_s, "force_N": list(p.force_N)} for p in self.pushes],
        }
        if self.dt is not None:
            out["dt"] = self.dt
        if self.track_last_s is not None:
            out["track_last_s"] = self.track_last_s
        return out


# ---------------------------------------------------------------------------------------------
# Parsing and validation.


def _fail(where: str, field: str, message: str) -> None:
    raise ScenarioError(f"scenario {where}: {field}: {message}" if field else f"scenario {where}: {message}")


def _number(value: Any, where: str, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(where, field, f"expected a number, got {json.dumps(value)}")
    if not math.isfinite(value):
        _fail(where, field, f"must be finite, got {value}")
    return float(value)


def _fields(data: Any, where: str, field: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    if not isinstance(data, dict):
        _fail(where, field, f"expected an object, got {json.dumps(data)}")
    prefix = f"{field}." if field else ""
    for key in data:
        if key not in required and key not in optional:
            allowed = ", ".join(required + optional)
            _fail(where, f"{prefix}{key}", f"unknown field (allowed: {allowed})")
    for key in required:
        if key not in data:
            _fail(where, f"{prefix}{key}", "missing field")


def _parse_command(data: Any, where: str, field: str) -> Command:
    _fields(data, where, field, ("t", "vx", "vy"), ("yaw_rate",))
    yaw_rate = _number(data["yaw_rate"], where, f"{field}.yaw_rate") if "yaw_rate" in data else 0.0
    return Command(*(_number(data[k], where, f"{field}.{k}") for k in ("t", "vx", "vy")), yaw_rate)


def _parse_push(data: Any, where: str, field: str, duration_s: float) -> Push:
    _fields(data, where, field, ("t", "duration_s", "force_N"))
    t = _number(data["t"], where, f"{field}.t")
    length = _number(data["duration_s"], where, f"{field}.duration_s")
    if t < 0 or t >= duration_s:
        _fail(where, f"{field}.t", f"must be in [0, duration_s={duration_s}), got {t}")
    if length <= 0:
        _fail(where, f"{field}.duration_s", f"must be > 0, got {length}")
    force = data["force_N"]
    if not isinstance(force, list) or len(force) != 3:
        _fail(where, f"{field}.force_N", f"expected a list of 3 numbers [fx, fy, fz], got {json.dumps(force)}")
    fx, fy, fz = (_number(f, where, f"{field}.force_N[{i}]") for i, f in enumerate(force))
    return Push(t, length, (fx, fy, fz))


def parse_scenario(data: Any, where: str = "<dict>") -> Scenario:
    """Validates a decoded scenario file (see the module docstring). `where` names it in errors."""
    _fields(data, where, "", ("name", "duration_s", "commands"), ("pushes", "dt", "track_last_s"))
    name = data["name"]
    if not isinstance(name, str) or not _NAME_RE.match(name):
        _fail(where, "name", f"expected a non-empty string of letters, digits and _.+-, got {json.dumps(name)}")
    duration_s = _number(data["duration_s"], where, "duration_s")
    if duration_s <= 0:
        _fail(where, "duration_s", f"must be > 0, got {duration_s}")

    raw_commands = data["commands"]
    if not isinstance(raw_commands, list):
        _fail(where, "commands", f"expected a list, got {json.dumps(raw_commands)}")
    if not raw_commands:
        _fail(where, "commands", "must hold at least one command")
    commands = tuple(_parse_command(c, where, f"commands[{i}]") for i, c in enumerate(raw_commands))
    if commands[0].t != 0.0:
        _fail(where, "commands[0].t", f"the first command must start at t = 0, got {commands[0].t}")
    for i in range(1, len(commands)):
        if commands[i].t <= commands[i - 1].t:
            _fail(where, f"commands[{i}].t", f"command times must increase strictly, got {commands[i].t} after {commands[i - 1].t}")
        if commands[i].t >= duration_s:
            _fail(where, f"commands[{i}].t", f"must be < duration_s={duration_s}, got {commands[i].t}")

    raw_pushes = data.get("pushes", [])
    if not isinstance(raw_pushes, list):
        _fail(where, "pushes", f"expected a list, got {json.dumps(raw_pushes)}")
    pushes = tuple(_parse_push(p, where, f"pushes[{i}]", duration_s) for i, p in enumerate(raw_pushes))

    dt = None
    if "dt" in data:
        dt = _number(data["dt"], where, "dt")
        ratio = PAPER_CONTROL_DT_S / dt if dt > 0 else 0.0
        if dt <= 0 or dt > PAPER_CONTROL_DT_S or abs(ratio - round(ratio)) > 1e-6:
            _fail(where, "dt", f"must be > 0 and divide the {PAPER_CONTROL_DT_S} s control period, got {dt}")
    track_last_s = None
    if "track_last_s" in data:
        track_last_s = _number(data["track_last_s"], where, "track_last_s")
        if not 0 < track_last_s <= duration_s:
            _fail(where, "track_last_s", f"must be in (0, duration_s={duration_s}], got {track_last_s}")
    return Scenario(name, duration_s, commands, pushes, dt, track_last_s)


def load_scenario(path_or_name: str | pathlib.Path) -> Scenario:
    """A scenario from a JSON file, or a built-in scenario by name ('fixed_speed', or one of `extended_scenarios`)."""
    builtin = {**builtin_scenarios(), **extended_scenarios()}
    if str(path_or_name) in builtin and not pathlib.Path(path_or_name).is_file():
        return builtin[str(path_or_name)]
    path = pathlib.Path(path_or_name)
    if not path.is_file():
        raise ScenarioError(f"scenario {path_or_name}: no such file, and not a built-in scenario (try one of: {', '.join(builtin)})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ScenarioError(f"scenario {path}: not valid JSON: {error.msg} at line {error.lineno} column {error.colno}") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError(f"scenario {path}: cannot read: {error}") from None
    return parse_scenario(data, str(path))


# ---------------------------------------------------------------------------------------------
# The built-in suite.


def constant_speed(name: str, vx: float, vy: float, duration_s: float, pushes: tuple[Push, ...] = (),
                   yaw_rate: float = 0.0) -> Scenario:
    """A scenario named `name` of duration_s at one command (vx, vy) m/s, yaw_rate rad/s, with the pushes."""
    return Scenario(name, duration_s, (Command(0.0, vx, vy, yaw_rate),), pushes)


def push_test(name: str, vx: float, force_N: tuple[float, float, float], duration_s: float = 10.0) -> Scenario:
    """Walk at vx; a 0.1-s push at t = 2 s (paper Section IV-B)."""
    return constant_speed(name, vx, 0.0, duration_s, (Push(2.0, 0.1, force_N),))


# Fig. 7: a staircase through the trained range, 3 s a level (about 8 steps), then sideways.
_VARYING = ((0, 0.0, 0.0), (3, 0.5, 0.0), (6, 1.0, 0.0), (9, 0.5, 0.0), (12, 0.0, 0.0), (15, -0.5, 0.0),
            (18, 0.0, 0.0), (21, 0.0, 0.3), (24, 0.0, -0.3), (27, 0.0, 0.0))


def _speed_name(axis: str, value: float) -> str:
    return f"speed_{axis}_{value:+.1f}"


def _push_name(direction: str, force: float, vx: float) -> str:
    return f"push_{direction}_{force:g}N_vx_{vx:+.1f}"


def builtin_scenarios() -> dict[str, Scenario]:
    """Name -> scenario for the paper's Section IV tests and the speed/push tests of training."""
    scenarios = [
        constant_speed("fixed_speed", 0.5, 0.0, 20.0),  # Fig. 6
        Scenario("varying_speed", 30.0, tuple(Command(float(t), vx, vy) for t, vx, vy in _VARYING), track_last_s=30.0),  # Fig. 7
    ]
    # Figs. 8 and 9: 25 N forward at 0 and 0.5 m/s, backward at 0 and 0.8 m/s.
    for direction, sign, speeds in (("forward", 1.0, (0.0, 0.5)), ("backward", -1.0, (0.0, 0.8))):
        for vx in speeds:
            scenarios.append(push_test(_push_name(direction, 25, vx), vx, (sign * 25.0, 0.0, 0.0)))
    for vx in (-0.5, 0.0, 0.5, 1.0):
        scenarios.append(constant_speed(_speed_name("vx", vx), vx, 0.0, 15.0))
    for vy in (-0.3, 0.3):
        scenarios.append(constant_speed(_speed_name("vy", vy), 0.0, vy, 15.0))
    # The paper's survived pushes: 40 N forward, 45 N backward.
    for direction, force in (("forward", 40.0), ("backward", -45.0)):
        for vx in (0.0, 0.5):
            scenarios.append(push_test(_push_name(direction, abs(force), vx), vx, (force, 0.0, 0.0)))
    return {s.name: s for s in scenarios}


# The extended commands: a group of built-in scenarios outside the paper's suite (and the gates), which the
# recipe does not train yet: turning in place, circles, and speeds beyond the trained range.
EXTENDED_GROUP = "extended_commands"


def extended_scenarios() -> dict[str, Scenario]:
    """Name -> scenario of the extended commands (15 s each at one command)."""
    scenarios = [constant_speed(f"turn_in_place_{r:+.1f}", 0.0, 0.0, 15.0, yaw_rate=r) for r in (0.5, -0.5)]
    scenarios += [constant_speed(f"circle_vx_+0.5_yaw_{r:+.1f}", 0.5, 0.0, 15.0, yaw_rate=r) for r in (0.3, -0.3)]
    scenarios += [constant_speed(_speed_name("vx", vx), vx, 0.0, 15.0) for vx in (1.5, -1.0)]
    scenarios += [constant_speed(_speed_name("vy", vy), 0.0, vy, 15.0) for vy in (0.5, -0.5)]
    return {s.name: s for s in scenarios}


# Analyses of the suite besides the scenarios: largest survivable push (4 directions), Fig. 10 limit
# cycles and symmetry (from fixed_speed), Floquet multipliers. The first and last are slow.
ANALYSES = ("push_search", "limit_cycle", "floquet")
SLOW_ANALYSES = ("push_search", "floquet")

PUSH_DIRECTIONS = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


def push_search_scenario(direction: str, force_N: float, vx: float = 0.5, duration_s: float = 10.0) -> Scenario:
    """One probe of the largest-push search: walk at vx, push `force_N` in `direction` at t = 2 s."""
    ux, uy = PUSH_DIRECTIONS[direction]
    return push_test(f"push_search_{direction}_{force_N:.1f}N", vx, (ux * force_N, uy * force_N, 0.0), duration_s)


def num_ticks(duration_s: float, dt: float) -> int:
    """The ticks of `dt` seconds in duration_s (robust to floating-point noise)."""
    return int(math.floor(duration_s / dt + _TIME_TOL))
