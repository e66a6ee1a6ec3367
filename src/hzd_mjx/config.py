"""Typed, frozen configuration: nested dataclasses loaded from YAML presets, overridable by `a.b=v`.

A preset (configs/NAME.yaml) only lists what differs from the defaults. Unknown keys and bad
values raise `ConfigError` with a one-line message naming the key, before anything is compiled. Float
fields take every usual notation (5e-4 and 1e3 too, which YAML 1.1 reads as strings) and must be finite.

`train.stages` lists the stages of one run (`StageConfig`): each stage's config is the base config with
the stage's overrides on top (`stage_config`), and the command line's overrides win over every stage
(`load_config` writes them into the stages that set the same keys).

This module holds `Config` (the sections together, and the checks across them) and the loading, overriding
and saving. The sections' dataclasses, with their defaults and checks, and `ConfigError` are
`hzd_mjx.config_sections`'s, re-exported here: import them from this module.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import re
import types
import typing
from typing import Any

import yaml

# `NAME as NAME`: re-exported for `from hzd_mjx.config import NAME`, not used in this module.
from hzd_mjx.config_sections import (
    LATERAL_DERIVATIVES as LATERAL_DERIVATIVES,
    MAX_LATENCY_TICKS as MAX_LATENCY_TICKS,
    STAGE_FIXED_KEYS,
    STEP_END_POSTURES as STEP_END_POSTURES,
    STOP_WHEN as STOP_WHEN,
    ConfigError,
    ControllerConfig,
    EnvConfig,
    ESConfig,
    PolicyConfig,
    RandomizeConfig as RandomizeConfig,
    Range as Range,
    RewardConfig,
    StageConfig,
    StageUntil,
    TrainConfig,
    require,
)


@dataclasses.dataclass(frozen=True)
class Config:
    env: EnvConfig = EnvConfig()
    reward: RewardConfig = RewardConfig()
    controller: ControllerConfig = ControllerConfig()
    policy: PolicyConfig = PolicyConfig()
    es: ESConfig = ESConfig()
    train: TrainConfig = TrainConfig()

    def check(self) -> None:
        """Every setting, and every stage's resolved config (`stage_config`); raises ConfigError."""
        self.check_settings()
        for index in range(len(self.train.stages)):
            stage_config(self, index)

    def check_settings(self) -> None:
        for field in dataclasses.fields(self):
            getattr(self, field.name).check(field.name)
        # The policy clips its inputs to these ranges: a command outside would look like the nearest one in range.
        for command, observed in (("command_vx_range", "vx_range_mps"), ("command_vy_range", "vy_range_mps")):
            low, high = getattr(self.env, command)
            observed_low, observed_high = getattr(self.policy, observed)
            require(observed_low <= low and high <= observed_high, f"env.{command}",
                   f"{[low, high]} must lie inside policy.{observed} {[observed_low, observed_high]}, the policy's input range")
        # The numba kernel, which trains on native and runs every evaluation and gate, keeps each layer's
        # activations in 64 floats (kernel/policy.py).
        require(max(self.policy.hidden_sizes, default=0) <= 64, "policy.hidden_sizes",
               f"at most 64 units per layer (the numba kernel's limit), got {list(self.policy.hidden_sizes)}")


# ---------------------------------------------------------------------------------------------
# Loading, overrides, saving.


# Float notations YAML 1.1 leaves as strings (5e-4, 1e3, -.5, inf) besides those it reads as floats.
_FLOAT = re.compile(r"[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|inf|infinity|nan)", re.IGNORECASE)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Converts a YAML value to the field's annotated type, or raises ConfigError naming the key."""
    origin = typing.get_origin(annotation)
    if annotation is bool:
        require(isinstance(value, bool), key, f"expected true/false, got {value!r}")
        return value
    if annotation is int:
        require(isinstance(value, int) and not isinstance(value, bool), key, f"expected an integer, got {value!r}")
        return value
    if annotation is float:
        number = float(value) if isinstance(value, str) and _FLOAT.fullmatch(value) else value
        require(isinstance(number, (int, float)) and not isinstance(number, bool), key, f"expected a number, got {value!r}")
        try:
            number = float(number)
        except OverflowError:  # an integer beyond float's range
            number = math.inf
        require(math.isfinite(number), key, f"must be a finite number, got {value!r}")
        return number
    if annotation is str:
        require(isinstance(value, str), key, f"expected a string, got {value!r}")
        return value
    if annotation is StageConfig:
        return _build_stage(value, key)
    if origin is tuple:
        args = typing.get_args(annotation)
        require(isinstance(value, (list, tuple)), key, f"expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        require(len(value) == len(args), key, f"expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported config annotation {annotation} at {key}")
        return None if value is None else _coerce(value, args[0], key)  # `X | None`: YAML null is None
    raise TypeError(f"unsupported config annotation {annotation} at {key}")


# Keys the config no longer has, each with the one value that means what the config now always does (older
# run directories' config.yaml and user presets carry them) and why it went; any other value is an error.
RETIRED_KEYS: dict[str, tuple[Any, str]] = {
    "train.native_tick": ("numba", "training on native always runs the numba kernel; the JAX reference tick "
                                   "is `python -m hzd_mjx.evaluate --tick jax` and the tests'"),
}


def _build(cls: type, data: Any, prefix: str) -> Any:
    require(isinstance(data, dict), prefix or "config", f"expected a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        if name not in fields and key in RETIRED_KEYS:
            kept, why = RETIRED_KEYS[key]
            require(value == kept, key, f"was removed ({why}); only {kept!r}, what it now always is, is accepted")
            continue
        require(name in fields, key, "unknown key")
        annotation = hints[name]
        if dataclasses.is_dataclass(annotation):
            kwargs[name] = _build(annotation, value, key)
        else:
            kwargs[name] = _coerce(value, annotation, key)
    return cls(**kwargs)


def _flatten(mapping: dict, prefix: str = "") -> dict[str, Any]:
    """{'env': {'episode_steps': 1}, 'es.sigma': 2} -> {'env.episode_steps': 1, 'es.sigma': 2}."""
    flat: dict[str, Any] = {}
    for name, value in mapping.items():
        key = f"{prefix}{name}"
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{key}."))
        else:
            flat[key] = value
    return flat


def _freeze(value: Any, key: str) -> Any:
    """A stage override's YAML value, hashable: lists become tuples."""
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v, f"{key}[{i}]") for i, v in enumerate(value))
    require(not isinstance(value, dict), key, f"expected a value, got the mapping {value!r}")
    return value


_STAGE_KEYS = ("name", "until", "overrides")


def _build_stage(data: Any, key: str) -> StageConfig:
    """One `train.stages` entry -> StageConfig; errors name the stage: "train.stages[1] 'long': until: ..."."""
    require(isinstance(data, dict), key, f"expected a mapping with {', '.join(_STAGE_KEYS)}, got {data!r}")
    name = data.get("name")
    require(isinstance(name, str) and bool(name), f"{key}: name", f"expected a non-empty string, got {name!r}")
    where = f"{key} {name!r}"
    unknown = [str(k) for k in data if k not in _STAGE_KEYS]
    require(not unknown, f"{where}: {unknown[0] if unknown else ''}", f"unknown key (a stage has {', '.join(_STAGE_KEYS)})")
    until = None
    if data.get("until") is not None:
        until = _build(StageUntil, data["until"], f"{where}: until")
        until.check(where)
    raw = data.get("overrides") or {}
    require(isinstance(raw, dict), f"{where}: overrides", f"expected a mapping of config keys to values, got {raw!r}")
    overrides = []
    for name_, value in _flatten(raw).items():
        require(bool(_KEY.fullmatch(name_)), f"{where}: overrides: {name_}", "expected a dotted config key")
        require(name_ not in STAGE_FIXED_KEYS, f"{where}: overrides: {name_}", "fixed for the whole run, a stage cannot change it")
        overrides.append((name_, _freeze(value, f"{where}: overrides: {name_}")))
    return StageConfig(name=name, until=until, overrides=tuple(overrides))


def stage_config(config: Config, index: int) -> Config:
    """The resolved config of stage `index` of config.train.stages: the base config with the stage's
    overrides on top (stages do not accumulate). Raises ConfigError naming the stage and the key."""
    stage = config.train.stages[index]
    where = f"train.stages[{index}] {stage.name!r}"
    data = to_dict(config)
    for key, value in stage.overrides:
        node, parts = data, key.split(".")
        for part in parts[:-1]:
            require(isinstance(node.get(part), dict), f"{where}: overrides: {key}", "unknown key")
            node = node[part]
        node[parts[-1]] = value
    try:
        resolved = _build(Config, data, "")
        resolved.check_settings()
    except ConfigError as error:
        raise ConfigError(f"config: {where}: overrides: {str(error).removeprefix('config: ')}") from None
    if stage.until is not None and stage.until.mean_episode_s:
        episode_s = resolved.env.episode_steps * resolved.env.physics_dt_s
        require(stage.until.mean_episode_s <= episode_s, f"{where}: until.mean_episode_s",
               f"{stage.until.mean_episode_s:g} s is longer than the stage's episodes "
               f"({episode_s:g} s: env.episode_steps * env.physics_dt_s)")
    return resolved


def _pin_command_line(data: dict, command_line: dict[str, Any]) -> dict:
    """The command line's overrides win over every stage: written into the stages that set the same keys."""
    stages = data.get("train", {}).get("stages") if isinstance(data.get("train"), dict) else None
    if not isinstance(stages, list) or not command_line:
        return data
    pinned = []
    for stage in stages:
        if isinstance(stage, dict) and isinstance(stage.get("overrides"), dict):
            flat = _flatten(stage["overrides"])
            flat.update({k: v for k, v in command_line.items() if k in flat})
            stage = {**stage, "overrides": flat}
        pinned.append(stage)
    return _merge(data, {"train": {"stages": pinned}})


def _merge(base: dict, update: dict) -> dict:
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*")


def parse_override(text: str) -> dict:
    """'es.sigma=0.05' -> {'es': {'sigma': 0.05}} (the value is parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"config: override {text!r}: expected KEY=VALUE, e.g. es.sigma=0.05")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not _KEY.fullmatch(key):
        raise ConfigError(f"config: override {text!r}: expected KEY=VALUE with a dotted KEY, e.g. es.sigma=0.05")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except (yaml.YAMLError, ValueError, RecursionError) as error:  # ValueError: an integer of > 4300 digits
        raise ConfigError(f"config: {key}: the value {raw!r} is not valid YAML ({error.__class__.__name__})") from None
    out: dict = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def to_dict(config: Config) -> dict:
    """The resolved config as plain YAML-able data (tuples become lists)."""

    def convert(value: Any) -> Any:
        if isinstance(value, StageConfig):
            return {"name": value.name, "until": None if value.until is None else value.until.to_dict(),
                    "overrides": {key: convert(v) for key, v in value.overrides}}
        if dataclasses.is_dataclass(value):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple):
            return [convert(v) for v in value]
        return value

    return convert(config)


def from_dict(data: dict) -> Config:
    config = _build(Config, data or {}, "")
    config.check()
    return config


PRESET_DIR = pathlib.Path(__file__).resolve().parents[2] / "configs"


def resolve_preset(name_or_path: str | pathlib.Path) -> pathlib.Path:
    """A YAML path, or the name of a preset in configs/ ('smoke' -> configs/smoke.yaml)."""
    path = pathlib.Path(name_or_path)
    if path.exists() and not path.is_dir():
        return path
    for directory in (PRESET_DIR, pathlib.Path.cwd() / "configs"):
        candidate = directory / f"{name_or_path}.yaml"
        if candidate.is_file():
            return candidate
    if path.is_dir():
        raise ConfigError(f"config: {path}: is a directory, not a YAML file or a preset name")
    raise ConfigError(f"config: no such config file or preset: {name_or_path}")


EXTENDS_KEY = "extends"  # a preset's top-level key naming the preset (or YAML file) it builds on


def read_preset(path: str | pathlib.Path, _seen: tuple[pathlib.Path, ...] = ()) -> dict:
    """A preset's data with what it `extends` merged underneath: the base preset's mapping, then this file's
    keys on top (mappings merge key by key; any other value, `train.stages` included, replaces the base's).
    `extends` takes a preset name or a YAML path (relative paths from the file's folder first); chains are
    followed, and a cycle is a ConfigError."""
    resolved = resolve_preset(path)
    try:
        loaded = yaml.safe_load(resolved.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"config: {resolved}: cannot be read ({error.__class__.__name__})") from None
    except (yaml.YAMLError, ValueError, RecursionError) as error:
        raise ConfigError(f"config: {resolved}: not valid YAML ({error.__class__.__name__})") from None
    data = loaded or {}
    require(isinstance(data, dict), str(resolved), "expected a mapping at the top level")
    if EXTENDS_KEY not in data:
        return data
    base = data.pop(EXTENDS_KEY)
    require(isinstance(base, str) and bool(base), f"{resolved}: {EXTENDS_KEY}", f"expected a preset name or a YAML path, got {base!r}")
    sibling = resolved.parent / base
    base_path = resolve_preset(sibling if sibling.is_file() else base)
    chain = (*_seen, resolved.resolve())
    require(base_path.resolve() not in chain, f"{resolved}: {EXTENDS_KEY}",
           f"{base!r} extends back to this file (a cycle: {' -> '.join(p.name for p in (*chain, base_path))})")
    return _merge(read_preset(base_path, chain), data)


def load_config(path: str | pathlib.Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Defaults <- YAML file (if any, with the preset it `extends`, `read_preset`) <- overrides; validated."""
    data: dict = read_preset(path) if path is not None else {}
    command_line: dict[str, Any] = {}
    for text in overrides:
        parsed = parse_override(text)
        data = _merge(data, parsed)
        command_line.update({k: v for k, v in _flatten(parsed).items() if k != "train.stages"})
    return from_dict(_pin_command_line(data, command_line))


# The last line `save_config` writes: a config.yaml without it was cut short (or written before it existed).
END_MARKER = "# end of the resolved config (hzd_mjx)"
# Keys a run's config.yaml may lack when it was written before END_MARKER existed; they take their defaults.
KEYS_NEWER_THAN_MARKER = frozenset({"train.gate_timeout_s"})


def load_saved_config(path: str | pathlib.Path, overrides: typing.Sequence[str] = ()) -> Config:
    """A run's config.yaml (as `save_config` wrote it: every key of every section, then END_MARKER) <- overrides.

    A file without END_MARKER that lacks keys (truncated, emptied, or not written by a run) raises ConfigError
    naming the file and the keys, rather than loading the defaults in their place; only KEYS_NEWER_THAN_MARKER
    may be missing from a file written before the marker. Keys added to the config after a file with the marker
    was written take their defaults."""
    path = pathlib.Path(path)
    data = read_preset(path)
    require(EXTENDS_KEY not in data, str(path), f"a run's saved config has no {EXTENDS_KEY!r}")
    complete = path.read_text(errors="replace").rstrip("\n").endswith(END_MARKER)
    missing = sorted(set(_flatten(to_dict(Config()))) - set(_flatten(data)) - KEYS_NEWER_THAN_MARKER)
    if missing and not complete:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        raise ConfigError(f"config: {path}: incomplete, without {shown} (a damaged or foreign file; restore it, "
                          "or start a new run in another --run-dir)")
    return load_config(path, overrides)


def save_config(config: Config, path: str | pathlib.Path) -> None:
    """Writes the YAML beside `path` and renames it over `path`: a crash never leaves half a config (an
    empty config.yaml would load as the defaults)."""
    path = pathlib.Path(path)
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(yaml.safe_dump(to_dict(config), sort_keys=False) + END_MARKER + "\n")
    partial.replace(path)
