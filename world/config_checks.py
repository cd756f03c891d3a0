"""Checks the config dataclasses run once, in their own ``__post_init__`` (world/config.py,
agent/config.py).

Every error is a ValueError that names the field (``FilterConfig.estimator.kind``) and what is
allowed.
`check_literals` checks every ``Literal[...]`` field of a dataclass against its allowed values.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing


@functools.cache
def _hints(cls: type) -> dict[str, object]:
    return typing.get_type_hints(cls)


@functools.cache
def _literal_fields(cls: type) -> tuple[tuple[str, tuple], ...]:
    hints = _hints(cls)
    return tuple(
        (f.name, typing.get_args(hints[f.name]))
        for f in dataclasses.fields(cls)
        if typing.get_origin(hints[f.name]) is typing.Literal
    )


def check_literals(config: object) -> None:
    """Each ``Literal[...]`` field holds one of its values."""
    for name, allowed in _literal_fields(type(config)):
        value = getattr(config, name)
        if value not in allowed:
            raise ValueError(
                f"{type(config).__name__}.{name} must be one of "
                f"{', '.join(repr(a) for a in allowed)}; got {value!r}"
            )


def check_number(
    config: object,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    optional: bool = False,
) -> None:
    """getattr(config, name) is a finite real (an int if `integer`) within [low, high] (open ends as
    given)."""
    value = getattr(config, name)
    label = f"{type(config).__name__}.{name}"
    if value is None and optional:
        return
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ValueError(
            f"{label} must be {'an integer' if integer else 'a number'}, got {value!r}"
        )
    if low is not None and high is not None:
        allowed = f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    elif low is not None:
        allowed = f"{'>' if low_open else '>='} {low}"
    elif high is not None:
        allowed = f"{'<' if high_open else '<='} {high}"
    else:
        allowed = "finite"
    if (
        not math.isfinite(value)
        or (low is not None and (value <= low if low_open else value < low))
        or (high is not None and (value >= high if high_open else value > high))
    ):
        raise ValueError(f"{label} must be {allowed}, got {value!r}")


def check_nested(config: object) -> None:
    """Every field whose declared type is a dataclass holds an instance of it (not a dict or
    None)."""
    hints = _hints(type(config))
    for f in dataclasses.fields(config):
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind) and not isinstance(getattr(config, f.name), kind):
            raise ValueError(
                f"{type(config).__name__}.{f.name} must be a {kind.__name__}, "
                f"got {type(getattr(config, f.name)).__name__}"
            )
