"""The one module of checks: every rule about a value that comes from outside, written once.

protocol/ (wire messages), agent/ (a robot's inputs: observations, classifier output, gossip) and
the config dataclasses (world/config.py, agent/config.py) all call these. A leaf: numpy and the
standard library only; it imports neither protocol/ nor agent/, so both layers can use it.

A failed check raises `CheckError(reason, message)`, a ValueError whose message names the value and
what is allowed; `reason` is one of `FAILURES`. Each layer turns it into its own error where it
needs one (protocol: ProtocolError with the same reason; agent: InvalidInput with a drop tag).
Numbers accept Python and numpy scalars, never ``bool``; arrays come back read-only, copied only
when the caller's array is writeable or of another dtype.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import re
import typing
from collections.abc import Iterable

import numpy as np

#: What a failed check says is wrong (the wire's drop reasons use the same words).
FAILURES = ("malformed", "bad_value", "too_large", "id_out_of_range", "bad_belief")

#: |sum - 1| above this is "not a probability vector": the one tolerance of the project. Every
#: vector is made in float64 (classifier softmax, fusion) and is ~1e-16 off; a float32 softmax of
#: <= 64 classes is < 64 * 6e-8 ~ 4e-6 off at worst, ~1e-7 typically.
PROBABILITY_SUM_TOLERANCE = 1e-6

#: A robot's localization status (agent/recovery.py sets it, EstimateMsg carries it, RunLog codes
#: it by index).
STATUSES = ("global", "tracking", "lost")

BELIEF_FLOATS = 7  # a belief summary: x_m, y_m, cov_xx, cov_xy, cov_yx, cov_yy [m^2], confidence
MAX_BELIEF_ABS_M = 1e7  # |x|, |y| of a belief summary (also without map bounds)
MAX_BELIEF_VARIANCE_M2 = 1e6  # (1 km)^2: a summary claiming more is absurd


class CheckError(ValueError):
    """A value a check rejects. `reason` is one of FAILURES; str() is the message alone."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in FAILURES:
            raise ValueError(f"unknown CheckError reason {reason!r}")
        super().__init__(message)
        self.reason = reason
        self.message = message


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ---- numbers ---------------------------------------------------------------------------------
_PLAIN_INTEGER, _PLAIN_REAL = (int,), (float, int)  # type(True) is bool: not plain


def number(
    name: str,
    value: object,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    reason: str = "bad_value",
) -> float | int:
    """A finite real (an int if `integer`) within low..high (open ends as given), as float / int.

    Wrong type: 'malformed'; NaN, inf or out of range: `reason`."""
    if type(value) not in (_PLAIN_INTEGER if integer else _PLAIN_REAL):  # the ABCs are slow
        kind = numbers.Integral if integer else numbers.Real
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, kind):
            what = "an integer" if integer else "a number"
            raise CheckError("malformed", f"{name} must be {what}, got {_shown(value)}")
    value = int(value) if integer else float(value)
    if (
        (not integer and not math.isfinite(value))
        or (low is not None and (value <= low if low_open else value < low))
        or (high is not None and (value >= high if high_open else value > high))
    ):
        raise CheckError(
            reason, f"{name} must be {_allowed(low, high, low_open, high_open)}, got {value!r}"
        )
    return value


def _allowed(low, high, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f"in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if low is not None:
        return f"{'>' if low_open else '>='} {low}"
    if high is not None:
        return f"{'<' if high_open else '<='} {high}"
    return "finite"


def integer(name: str, value: object, low: int, high: int, reason: str = "bad_value") -> int:
    """An int in [low, high)."""
    return number(name, value, low=low, high=high, high_open=True, integer=True, reason=reason)


def real(name: str, value: object, low: float | None = None, high: float | None = None) -> float:
    """A finite float in [low, high] (None: unbounded)."""
    return number(name, value, low=low, high=high)


def robot_id(name: str, value: object, n_robots: int | None = None) -> int:
    """A robot id: an int >= 0 (< n_robots when given); 'id_out_of_range' otherwise."""
    if n_robots is None:
        return number(name, value, low=0, integer=True, reason="id_out_of_range")
    return integer(name, value, 0, n_robots, reason="id_out_of_range")


def boolean(name: str, value: object) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise CheckError("malformed", f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def text(name: str, value: object, max_chars: int) -> str:
    if type(value) is not str:
        raise CheckError("malformed", f"{name} must be a str, got {type(value).__name__}")
    if len(value) > max_chars:
        raise CheckError("too_large", f"{name} has {len(value)} chars, more than {max_chars}")
    return value


def one_of(name: str, value: object, allowed: tuple) -> object:
    """One of `allowed` ('bad_value' otherwise)."""
    if value not in allowed:
        raise CheckError("bad_value", f"{name} {_shown(value)} not in {allowed}")
    return value


# ---- collections of ids ----------------------------------------------------------------------
def sequence(name: str, value: object, max_len: int) -> list:
    """The items of a list-like value (not a str, bytes or dict), at most `max_len` of them."""
    if type(value) in (list, tuple):
        if len(value) > max_len:
            raise CheckError("too_large", f"{name} has more than {max_len} items")
        return list(value)
    if isinstance(value, (str, bytes, bytearray, dict)) or not isinstance(value, Iterable):
        raise CheckError("malformed", f"{name} must be a sequence, got {type(value).__name__}")
    items = []
    for item in value:
        items.append(item)
        if len(items) > max_len:
            raise CheckError("too_large", f"{name} has more than {max_len} items")
    return items


def id_set(
    name: str, value: object, n_robots: int, max_len: int, exclude: int | None = None
) -> tuple[int, ...]:
    """At most `max_len` distinct robot ids in [0, n_robots), returned sorted; `exclude` must not
    be among them."""
    ids = [robot_id(f"{name}[]", item, n_robots) for item in sequence(name, value, max_len)]
    if len(set(ids)) != len(ids):
        raise CheckError("bad_value", f"{name} has repeated ids: {sorted(ids)}")
    if exclude is not None and exclude in ids:
        raise CheckError("bad_value", f"{name} contains the robot itself ({exclude})")
    return tuple(sorted(ids))


def pair_set(
    name: str, value: object, n_robots: int, max_len: int, ordered: bool = True
) -> tuple[tuple[int, int], ...]:
    """At most `max_len` distinct pairs (i, j) of ids in [0, n_robots), i != j, returned sorted
    with i < j. `ordered`: each pair must already have i < j."""
    pairs = []
    for item in sequence(name, value, max_len):
        ends = sequence(f"{name}[]", item, 3)
        if len(ends) != 2:
            raise CheckError("malformed", f"{name}: each pair must have 2 ids, got {len(ends)}")
        i, j = (robot_id(f"{name}[][]", end, n_robots) for end in ends)
        if i == j or (ordered and i > j):
            rule = "i < j" if ordered else "i != j"
            raise CheckError("bad_value", f"{name}: pair ({i}, {j}) breaks {rule}")
        pairs.append((min(i, j), max(i, j)))
    if len(set(pairs)) != len(pairs):
        raise CheckError("bad_value", f"{name} has repeated pairs")
    return tuple(sorted(pairs))


def groups(name: str, value: object, n_robots: int, max_len: int) -> tuple[tuple[int, ...], ...]:
    """At most `max_len` disjoint non-empty groups of ids in [0, n_robots), each sorted, sorted by
    first id."""
    result = [
        id_set(f"{name}[]", group, n_robots, max_len) for group in sequence(name, value, max_len)
    ]
    if any(len(group) == 0 for group in result):
        raise CheckError("bad_value", f"{name} has an empty group")
    members = [i for group in result for i in group]
    if len(set(members)) != len(members):
        raise CheckError("bad_value", f"{name}: groups overlap")
    return tuple(sorted(result))


def counters(name: str, value: object, max_items: int, pattern: re.Pattern) -> dict[str, int]:
    """str -> int >= 0 counters whose names match `pattern`, returned sorted by name."""
    if not isinstance(value, dict):
        raise CheckError("malformed", f"{name} must be a dict, got {type(value).__name__}")
    if len(value) > max_items:
        raise CheckError("too_large", f"{name} has {len(value)} entries, more than {max_items}")
    result = {}
    for key in sorted(value, key=str):
        if type(key) is not str or pattern.fullmatch(key) is None:
            raise CheckError("bad_value", f"{name}: bad counter name {_shown(key)}")
        result[key] = integer(f"{name}[{key!r}]", value[key], 0, 2**63)
    return result


# ---- arrays ----------------------------------------------------------------------------------
def frozen_array(name: str, value: object, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a read-only finite array of `dtype` and `shape` (None = any length).

    A float array accepts float, int and uint input; a uint8 array only uint8."""
    try:
        array = value if type(value) is np.ndarray else np.asarray(value)
    except (ValueError, TypeError) as error:
        raise CheckError("malformed", f"{name} is not an array: {error}") from None
    want = _dtype(dtype)
    kinds = "u" if want.kind == "u" else "fiu"
    if array.dtype.kind not in kinds or (want.kind == "u" and array.dtype != want):
        raise CheckError("malformed", f"{name} must be {want.name}, got dtype {array.dtype}")
    if array.shape != shape and (
        array.ndim != len(shape)
        or any(s is not None and s != n for s, n in zip(shape, array.shape))
    ):
        raise CheckError("bad_value", f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype != want or array.flags.writeable:
        array = array.astype(want, copy=True)
        array.setflags(write=False)
    if want.kind == "f" and not _all_finite(array):
        raise CheckError("bad_value", f"{name} has NaN or inf")
    return array


@functools.cache
def _dtype(name: str) -> np.dtype:
    return np.dtype(name)


#: Arrays up to this size are checked through a Python list: on a small vector (a probability
#: vector, a belief summary) each numpy reduction costs microseconds of call overhead, and a
#: gossip message carries two of them per robot.
_SMALL = 64


def _all_finite(array: np.ndarray) -> bool:
    """No NaN or inf in a float array. A small array's sum is finite exactly when every entry is,
    unless the sum overflows: then the entries themselves are tested."""
    if array.size <= _SMALL and math.isfinite(sum(array.ravel().tolist())):
        return True
    return bool(np.isfinite(array).all())


def probabilities(name: str, value: object, max_len: int | None = None) -> np.ndarray:
    """A read-only float64 probability vector: 1 to `max_len` entries, >= 0, sums to 1 (atol
    PROBABILITY_SUM_TOLERANCE). Not renormalised."""
    probs = frozen_array(name, value, "float64", (None,))
    if probs.size < 1 or (max_len is not None and probs.size > max_len):
        reason = "bad_value" if probs.size < 1 else "too_large"
        allowed = f"1..{max_len}" if max_len is not None else ">= 1"
        raise CheckError(reason, f"{name} has {probs.size} classes, allowed {allowed}")
    if probs.size <= _SMALL:
        # the common case in a few list operations (same verdict as below: a sum in another order
        # is a few ulps off, far inside half the tolerance); anything else takes the numpy path
        values = probs.tolist()
        if min(values) >= 0.0 and abs(sum(values) - 1.0) <= 0.5 * PROBABILITY_SUM_TOLERANCE:
            return probs
    if (probs < 0.0).any():
        raise CheckError("bad_value", f"{name} has negative probabilities")
    total = float(probs.sum())
    if abs(total - 1.0) > PROBABILITY_SUM_TOLERANCE:
        raise CheckError(
            "bad_value", f"{name} sums to {total!r}, not 1 (atol {PROBABILITY_SUM_TOLERANCE})"
        )
    return probs


def probability_rows_pass(table: np.ndarray) -> bool:
    """Every row of a (N, C) float64 table passes `probabilities` (C <= its max_len, checked by the
    caller): the same verdict for many vectors at once (a row sum within half the tolerance passes
    in any summation order)."""
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow fails the row: no warning
        return bool(
            np.isfinite(table).all()
            and (table >= 0.0).all()
            and (np.abs(table.sum(axis=1) - 1.0) <= 0.5 * PROBABILITY_SUM_TOLERANCE).all()
        )


def covariance(name: str, value: object, size: int) -> np.ndarray:
    """A read-only (size, size) float64 covariance: finite, symmetric (to 1e-9 relative), variances
    >= 0."""
    matrix = frozen_array(name, value, "float64", (size, size))
    scale = max(1.0, float(np.abs(matrix).max()))
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-9 * scale):
        raise CheckError("bad_value", f"{name} is not symmetric")
    if (np.diag(matrix) < 0.0).any():
        raise CheckError("bad_value", f"{name} has a negative variance")
    return matrix


def belief(
    name: str, value: object, bounds: tuple[float, float, float, float] | None = None
) -> np.ndarray:
    """A belief summary (agent/cooperation.py; on the wire GossipEntryWire.belief) as a read-only
    (BELIEF_FLOATS,) float64 vector [x_m, y_m, cov_xx, cov_xy, cov_yx, cov_yy, confidence], or
    CheckError('bad_belief'): the rules of `belief_numbers`."""
    try:
        array = frozen_array(name, value, "float64", (BELIEF_FLOATS,))  # finite
    except CheckError as error:
        raise CheckError("bad_belief", error.message) from None
    _finite_belief_rules(name, array.tolist(), bounds)
    return array


def belief_numbers(
    name: str, values: list[float], bounds: tuple[float, float, float, float] | None = None
) -> None:
    """The rules of a belief summary on its BELIEF_FLOATS numbers (Python floats, as from a float64
    array's tolist), or CheckError('bad_belief'): finite; |x|, |y| <= MAX_BELIEF_ABS_M and on
    `bounds` (`on_map`) when given; covariance exactly symmetric, positive semi-definite, variances
    <= MAX_BELIEF_VARIANCE_M2; confidence in [0, 1]."""
    if not all(map(math.isfinite, values)):
        raise CheckError("bad_belief", f"{name} has NaN or inf")
    _finite_belief_rules(name, values, bounds)


def _finite_belief_rules(
    name: str, values: list[float], bounds: tuple[float, float, float, float] | None
) -> None:
    """belief_numbers' rules after its finiteness test (which frozen_array makes for `belief`)."""
    x, y, cxx, cxy, cyx, cyy, confidence = values
    if max(abs(x), abs(y)) > MAX_BELIEF_ABS_M:
        raise CheckError("bad_belief", f"{name}: position ({x}, {y}) is absurd")
    if cxy != cyx:
        raise CheckError("bad_belief", f"{name}: covariance is not symmetric ({cxy} != {cyx})")
    if cxx < 0.0 or cyy < 0.0 or cxx * cyy - cxy * cxy < -1e-12 * max(1.0, cxx * cyy):
        raise CheckError("bad_belief", f"{name}: covariance is not positive semi-definite")
    if max(cxx, cyy) > MAX_BELIEF_VARIANCE_M2:
        raise CheckError("bad_belief", f"{name}: variance over {MAX_BELIEF_VARIANCE_M2} m^2")
    if not 0.0 <= confidence <= 1.0:
        raise CheckError("bad_belief", f"{name}: confidence {confidence} not in [0, 1]")
    if bounds is not None:
        on_map(name, values, bounds)


def beliefs_pass(
    table: np.ndarray, bounds: tuple[float, float, float, float] | None = None
) -> bool:
    """Every row of a (N, BELIEF_FLOATS) float64 table passes `belief` (and `on_map` with
    `bounds`): the same rules, in array operations, for many summaries at once."""
    if not np.isfinite(table).all():
        return False
    x, y, cxx, cxy, cyx, cyy, confidence = table.T
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow (NaN) fails the row
        ok = (
            (np.maximum(np.abs(x), np.abs(y)) <= MAX_BELIEF_ABS_M)
            & (cxy == cyx)
            & (cxx >= 0.0)
            & (cyy >= 0.0)
            & (cxx * cyy - cxy * cxy >= -1e-12 * np.maximum(1.0, cxx * cyy))
            & (np.maximum(cxx, cyy) <= MAX_BELIEF_VARIANCE_M2)
            & (confidence >= 0.0)
            & (confidence <= 1.0)
        )
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        ok &= (xmin <= x) & (x <= xmax) & (ymin <= y) & (y <= ymax)
    return bool(ok.all())


def on_map(name: str, belief, bounds: tuple[float, float, float, float]) -> None:
    """A checked belief summary's position (its first two numbers, array or list) lies in
    `bounds` (xmin, ymin, xmax, ymax) [m]."""
    xmin, ymin, xmax, ymax = bounds
    x, y = float(belief[0]), float(belief[1])
    if not (xmin <= x <= xmax and ymin <= y <= ymax):
        raise CheckError("bad_belief", f"{name}: position ({x}, {y}) is off the map")


# ---- config dataclasses (run once, in their own __post_init__) -------------------------------
# Every error names the field (``FilterConfig.estimator.kind``) and what is allowed.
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


def check_number(config: object, name: str, *, optional: bool = False, **rule) -> None:
    """getattr(config, name) passes `number` (low, high, low_open, high_open, integer); None
    too if `optional`."""
    value = getattr(config, name)
    if value is None and optional:
        return
    number(f"{type(config).__name__}.{name}", value, **rule)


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
