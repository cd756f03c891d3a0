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
    preset = "split"        # line | spread | split (world.config.FORMATION_PRESETS); keys below it
                            override

    [agent.fusion]
    mode = "wnbc"

Unknown keys, wrong types and out-of-range values are one clear ``ConfigError`` naming the file
and the dotted key (``world.camera.haze_rgb: expected 3 integers, got [200, 210]``). Both
``swarm sim`` and ``swarm run`` read the same file, so a run is reproducible from (config, seed).

TOML is read with tomllib and written with tomli-w; the nested frozen dataclasses are
(un)structured by one cattrs converter with strict hooks: no silent coercion (``1.5`` is not an
int, ``true`` is not a number), tuples from TOML arrays of the right length, finite floats only.
``write_config`` writes every value, so ``load_config(write_config(c)) == c`` exactly.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import cattrs
import tomli_w
from cattrs.errors import (
    AttributeValidationNote,
    ClassValidationError,
    ForbiddenExtraKeysError,
    IterableValidationError,
    IterableValidationNote,
)
from cattrs.gen import make_dict_structure_fn

from agent.config import AgentConfig
from world.config import FORMATION_PRESETS, FormationConfig, WorldConfig, formation_preset
from world.link_events import LinkEvent, LinkEventError, parse_link_events


class ConfigError(ValueError):
    """A configuration file or value that cannot be used."""


@dataclass(frozen=True)
class RunConfig:
    seed: int = 0
    steps: int = 400
    map_path: str | None = None  # None: the shipped default city
    model_path: str | None = None  # None: the shipped default model
    # trajectories.png, particles.png and errors.png in the run folder after the run (False:
    # metrics.json and run.mcap only; `swarm report RUN.mcap` draws them later)
    figures: bool = True
    world: WorldConfig = field(default_factory=WorldConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ConfigError(f"steps must be >= 1, got {self.steps}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")

    def replace(self, **changes: object) -> RunConfig:
        """Copy with top-level or dotted changes, e.g. ``replace(**{"agent.fusion.mode":
        "nbc"})``."""
        result = self
        for dotted, value in changes.items():
            result = _replace_dotted(result, dotted.split("."), value, dotted)
        return result

    def with_formation(self, name: str) -> RunConfig:
        """Copy with the named formation preset (world.config.FORMATION_PRESETS) replacing
        world.formation."""
        if name not in FORMATION_PRESETS:
            raise ConfigError(f"unknown formation {name!r} (known: {', '.join(FORMATION_PRESETS)})")
        return dataclasses.replace(
            self, world=dataclasses.replace(self.world, formation=formation_preset(name))
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---- files ----------------------------------------------------------------------------------
MAX_SEEDS = 10000


def parse_seeds(text: str) -> list[int]:
    """Seeds from "1000-1019", "3,5,8" or "0-3,10" (ranges inclusive, order kept, no repeats);
    ValueError if bad."""
    seeds: list[int] = []
    for item in (part.strip() for part in str(text).split(",")):
        if not item:
            raise ValueError(f"empty item in seed list {text!r}")
        low, dash, high = item.partition("-")
        try:
            first, last = int(low), int(high) if dash else int(low)
        except ValueError:
            raise ValueError(f"seed item {item!r} is not an integer or a range A-B") from None
        if first < 0 or last < first:
            raise ValueError(f"seed range {item!r} must be 0 <= A <= B")
        if len(seeds) + last - first + 1 > MAX_SEEDS:
            raise ValueError(f"more than {MAX_SEEDS} seeds in {text!r}")
        seeds.extend(range(first, last + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seed list {text!r} repeats a seed")
    return seeds


def read_toml_file(path: str | Path, what: str, error: type[Exception] = ConfigError) -> dict:
    """The table of the TOML file at ``path``; ``error(one line naming the file)`` if it cannot be
    read.

    ``what`` names the file's role in the message ("config file", "scenario file", "fault script").
    """
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read {what}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: {what} is not valid TOML: {exc}") from None


def load_scenario(path: str | Path, n_robots: int, steps: int) -> list[LinkEvent]:
    """Link events of a scenario TOML file (``[[event]] step = 50, action = "partition", ...``)."""
    data = read_toml_file(path, "scenario file")
    unknown = set(data) - {"event", "description"}
    if unknown:
        raise ConfigError(
            f"{path}: unknown key(s) {', '.join(sorted(unknown))} (expected [[event]] tables)"
        )
    try:
        return parse_link_events(data.get("event", []), str(path), n_robots, steps)
    except LinkEventError as exc:
        raise ConfigError(str(exc)) from None


def load_config(path: str | Path | None) -> RunConfig:
    """Defaults, overridden by the TOML file at ``path`` (if given)."""
    if path is None:
        return RunConfig()
    data = read_toml_file(path, "config file")
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def config_from_dict(data: dict) -> RunConfig:
    """A RunConfig from a TOML table or ``to_dict()`` output (e.g. a recorded run's metadata)."""
    return _structure(data, RunConfig, "")


def config_to_toml(config: RunConfig) -> str:
    """Every value of ``config`` as TOML (``None`` values are left out: they are the defaults)."""
    return tomli_w.dumps(_without_none(_CONVERTER.unstructure(config)))


def write_config(config: RunConfig, path: str | Path) -> None:
    """``config`` as a TOML file that ``load_config`` reads back equal."""
    Path(path).write_text(config_to_toml(config), encoding="utf-8")


def _without_none(table: dict) -> dict:
    return {
        key: _without_none(value) if isinstance(value, dict) else value
        for key, value in table.items()
        if value is not None
    }


# ---- the converter: strict types, errors naming the dotted key ------------------------------
class _ValueError(ValueError):
    """A leaf value of the wrong type or range (the message names no key: the path is added)."""


def _structure_int(value: object, _type: type) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _ValueError(f"expected an integer, got {type(value).__name__} {value!r}")
    return value


def _structure_float(value: object, _type: type) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _ValueError(f"expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise _ValueError(f"expected a finite number, got {value}")
    return float(value)


def _structure_str(value: object, _type: type) -> str:
    if not isinstance(value, str):
        raise _ValueError(f"expected a string, got {type(value).__name__} {value!r}")
    return value


def _structure_bool(value: object, _type: type) -> bool:
    if not isinstance(value, bool):
        raise _ValueError(f"expected true or false, got {type(value).__name__} {value!r}")
    return value


_ELEMENT_WORDS = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}


def _is_fixed_tuple(hint: object) -> bool:
    args = typing.get_args(hint)
    return typing.get_origin(hint) is tuple and bool(args) and Ellipsis not in args


def _tuple_hook(hint: object):
    """tuple[int, int, int] from a TOML array (or JSON list) of exactly that many elements."""
    args = typing.get_args(hint)
    same = all(a is args[0] for a in args)
    words = (
        f"{len(args)} {_ELEMENT_WORDS.get(args[0], 'values')}" if same else f"{len(args)} values"
    )

    def structure(value: object, _type: type) -> tuple:
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise _ValueError(f"expected {words}, got {value!r}")
        try:
            return tuple(_CONVERTER.structure(v, a) for v, a in zip(value, args))
        except _ValueError:
            raise _ValueError(f"expected {words}, got {value!r}") from None

    return structure


def _is_literal(hint: object) -> bool:
    return typing.get_origin(hint) is typing.Literal


def _literal_hook(hint: object):
    """A mode named by a ``Literal[...]`` field: one of its values, exactly."""
    allowed = typing.get_args(hint)

    def structure(value: object, _type: type):
        if isinstance(value, bool) or value not in allowed:
            names = ", ".join(repr(a) for a in allowed)
            raise _ValueError(f"expected one of {names}, got {value!r}")
        return value

    return structure


def _dataclass_hook(cls: type):
    """A table into ``cls``: unknown keys rejected; [world.formation] preset = "x" applies the
    preset first."""
    generated = make_dict_structure_fn(cls, _CONVERTER, _cattrs_forbid_extra_keys=True)

    def structure(value: object, _type: type):
        if not isinstance(value, dict):
            raise _ValueError(f"expected a table, got {type(value).__name__} {value!r}")
        if cls is FormationConfig and "preset" in value:
            name = value["preset"]
            if name not in FORMATION_PRESETS:
                raise _ValueError(
                    f"preset must be one of {', '.join(FORMATION_PRESETS)}, got {name!r}"
                )
            given = generated(value, cls)
            return formation_preset(
                name, **{key: getattr(given, key) for key in value if key != "preset"}
            )
        return generated(value, cls)

    return structure


_CONVERTER = cattrs.Converter(forbid_extra_keys=True, detailed_validation=True)
_CONVERTER.register_structure_hook(int, _structure_int)
_CONVERTER.register_structure_hook(float, _structure_float)
_CONVERTER.register_structure_hook(str, _structure_str)
_CONVERTER.register_structure_hook(bool, _structure_bool)
_CONVERTER.register_structure_hook_factory(_is_fixed_tuple, _tuple_hook)
_CONVERTER.register_structure_hook_factory(_is_literal, _literal_hook)
_CONVERTER.register_structure_hook_factory(dataclasses.is_dataclass, _dataclass_hook)


def _structure(value: object, hint: object, dotted: str):
    """``_CONVERTER.structure`` with any failure as one ConfigError line naming the dotted key."""
    try:
        return _CONVERTER.structure(value, hint)
    except Exception as exc:  # cattrs wraps every failure (ours and the dataclasses' own checks)
        raise ConfigError(_describe(exc, dotted)) from None


def _describe(exc: BaseException, dotted: str) -> str:
    """The first failure inside a cattrs error tree, as ``dotted.key: message``."""
    if isinstance(exc, ForbiddenExtraKeysError):
        known = ", ".join(f.name for f in dataclasses.fields(exc.cl))
        names = ", ".join(repr(_join(dotted, key)) for key in sorted(exc.extra_fields))
        return f"unknown key {names} (known: {known})"
    if isinstance(exc, (ClassValidationError, IterableValidationError)):
        inner = exc.exceptions[0]
        for note in getattr(inner, "__notes__", []):
            if isinstance(note, AttributeValidationNote):
                return _describe(inner, _join(dotted, note.name))
            if isinstance(note, IterableValidationNote):
                return _describe(inner, f"{dotted}[{note.index}]")
        return _describe(inner, dotted)
    message = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
    return f"{dotted}: {message}" if dotted else message


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _replace_dotted(obj, parts: list[str], value: object, dotted: str):
    names = {f.name for f in dataclasses.fields(obj)}
    if parts[0] not in names:
        raise ConfigError(f"unknown key {dotted!r}")
    if len(parts) == 1:
        hint = typing.get_type_hints(type(obj))[parts[0]]
        new = _structure(value, hint, dotted)
    else:
        new = _replace_dotted(getattr(obj, parts[0]), parts[1:], value, dotted)
    try:
        return dataclasses.replace(obj, **{parts[0]: new})
    except ConfigError:
        raise
    except ValueError as exc:  # a dataclass's own check
        raise ConfigError(f"{dotted}: {exc}") from None
