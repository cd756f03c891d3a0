"""Run configuration: world + agent settings, seed and length of a run, loadable from TOML.

A TOML file mirrors the dataclasses; every table and key is optional and overrides the default::

    seed = 7
    steps = 400

    [world]
    n_robots = 5
    comm_range_m = 6.0

    [world.camera]
    pixel_noise_std = 6.0

    [agent.filter]
    n_particles = 3000

    [world.formation]
    preset = "split"        # line | spread | split (world.config.FORMATION_PRESETS); keys below it override

    [agent.fusion]
    mode = "wnbc"

Unknown keys, wrong types and out-of-range values are one clear ``ConfigError`` naming the file
and the key. Both ``swarm sim`` and ``swarm run`` read the same file, so a run is reproducible
from (config, seed).
"""
from __future__ import annotations

import dataclasses
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

from agent.config import AgentConfig
from world.config import FORMATION_PRESETS, FormationConfig, WorldConfig, formation_preset


class ConfigError(ValueError):
    """A configuration file or value that cannot be used."""


@dataclass(frozen=True)
class RunConfig:
    seed: int = 0
    steps: int = 400
    map_path: str | None = None          # None: the shipped default city
    model_path: str | None = None        # None: the shipped default model
    world: WorldConfig = field(default_factory=WorldConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)

    def replace(self, **changes: object) -> "RunConfig":
        """Copy with top-level or dotted changes, e.g. ``replace(**{"agent.fusion.mode": "nbc"})``."""
        result = self
        for dotted, value in changes.items():
            result = _replace_dotted(result, dotted.split("."), value, dotted)
        result.validate()
        return result

    def with_formation(self, name: str) -> "RunConfig":
        """Copy with the named formation preset (world.config.FORMATION_PRESETS) replacing world.formation."""
        if name not in FORMATION_PRESETS:
            raise ConfigError(f"unknown formation {name!r} (known: {', '.join(FORMATION_PRESETS)})")
        result = dataclasses.replace(self, world=dataclasses.replace(self.world, formation=formation_preset(name)))
        result.validate()
        return result

    def validate(self) -> None:
        if self.steps < 1:
            raise ConfigError(f"steps must be >= 1, got {self.steps}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        # world and agent values check themselves (WorldConfig, AgentConfig __post_init__)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def load_config(path: str | Path | None) -> RunConfig:
    """Defaults, overridden by the TOML file at ``path`` (if given)."""
    if path is None:
        config = RunConfig()
        config.validate()
        return config
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        config = _from_dict(RunConfig, data, prefix="")
        config.validate()
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return config


def config_from_dict(data: dict) -> RunConfig:
    """Rebuild a RunConfig from ``to_dict()`` output (e.g. a recorded run's metadata)."""
    config = _from_dict(RunConfig, data, prefix="")
    config.validate()
    return config


def _from_dict(cls: type, data: object, prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    values = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if key not in fields:
            raise ConfigError(f"unknown key {name!r} (known: {', '.join(sorted(fields))})")
        values[key] = _coerce(hints[key], value, name)
    if cls is FormationConfig and "preset" in values:     # [world.formation] preset = "split": its values first
        if values["preset"] not in FORMATION_PRESETS:
            raise ConfigError(f"{prefix}preset must be one of {', '.join(FORMATION_PRESETS)}, got {values['preset']!r}")
        return _checked(formation_preset, values.pop("preset"), **values)
    return _checked(cls, **values)


def _checked(build, *args, **kwargs):
    """build(...), its ValueError (a config's own check) as a ConfigError."""
    try:
        return build(*args, **kwargs)
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _coerce(hint: object, value: object, name: str):
    if dataclasses.is_dataclass(hint):
        return _from_dict(hint, value, prefix=f"{name}.")
    if typing.get_origin(hint) is typing.Literal:
        if value not in typing.get_args(hint):
            raise ConfigError(f"{name} must be one of {', '.join(map(str, typing.get_args(hint)))}, got {value!r}")
        return value
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, type(int | None)) else (hint,)
    if value is None and type(None) in options:
        return None
    for option in options:
        if option is bool and isinstance(value, bool):
            return value
        if option is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        if option is float and isinstance(value, (int, float)) and not isinstance(value, bool):
            if value != value or value in (float("inf"), float("-inf")):
                raise ConfigError(f"{name} must be finite, got {value}")
            return float(value)
        if option is str and isinstance(value, str):
            return value
    expected = " or ".join(getattr(o, "__name__", str(o)) for o in options)
    raise ConfigError(f"{name} must be {expected}, got {type(value).__name__} {value!r}")


def _replace_dotted(obj, parts: list[str], value: object, dotted: str):
    names = {f.name for f in dataclasses.fields(obj)}
    if parts[0] not in names:
        raise ConfigError(f"unknown key {dotted!r}")
    if len(parts) == 1:
        hint = typing.get_type_hints(type(obj))[parts[0]]
        return _checked(dataclasses.replace, obj, **{parts[0]: _coerce(hint, value, dotted)})
    inner = _replace_dotted(getattr(obj, parts[0]), parts[1:], value, dotted)
    return _checked(dataclasses.replace, obj, **{parts[0]: inner})
