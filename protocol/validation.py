"""Field checks shared by the message constructors. Each raises ProtocolError with a reason.

Constructors accept Python or numpy scalars (``np.int64`` ids from ``np.argwhere`` are fine), never
``bool`` where a number is meant; arrays are frozen (read-only) and copied only when the caller's
array is writeable or of another dtype.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Iterable

import numpy as np

from agent.validation import PROBABILITY_SUM_TOLERANCE
from protocol.errors import ProtocolError
from protocol.limits import (
    ANGLE_ATOL_RAD,
    BELIEF_FLOATS,
    MAX_BELIEF_ABS_M,
    MAX_BELIEF_VARIANCE_M2,
    MAX_CLASSES,
    MAX_ROBOTS,
    MAX_STEP,
    MAX_TEXT_CHARS,
)

_COUNTER_NAME = re.compile(r"[a-z][a-z0-9_.]{0,47}")


def integer(name: str, value: object, low: int, high: int, reason: str = "bad_value") -> int:
    """An int in [low, high)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ProtocolError("malformed", f"{name} must be an int, got {type(value).__name__}")
    value = int(value)
    if not low <= value < high:
        raise ProtocolError(reason, f"{name} = {value} not in [{low}, {high})")
    return value


def step(name: str, value: object) -> int:
    return integer(name, value, 0, MAX_STEP)


def robot_id(name: str, value: object, n_robots: int = MAX_ROBOTS) -> int:
    return integer(name, value, 0, n_robots, reason="id_out_of_range")


def real(name: str, value: object, low: float = -math.inf, high: float = math.inf) -> float:
    """A finite float in [low, high]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ProtocolError("malformed", f"{name} must be a float, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError("bad_value", f"{name} must be finite, got {value}")
    if not low <= value <= high:
        raise ProtocolError("bad_value", f"{name} = {value} not in [{low}, {high}]")
    return value


def yaw(name: str, value: object) -> float:
    """A yaw wrapped to [-pi, pi] (a 1e-9 rad slack for rounding)."""
    return real(name, value, -math.pi - ANGLE_ATOL_RAD, math.pi + ANGLE_ATOL_RAD)


def boolean(name: str, value: object) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ProtocolError("malformed", f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def text(name: str, value: object, max_chars: int = MAX_TEXT_CHARS) -> str:
    if type(value) is not str:
        raise ProtocolError("malformed", f"{name} must be a str, got {type(value).__name__}")
    if len(value) > max_chars:
        raise ProtocolError("too_large", f"{name} has {len(value)} chars, more than {max_chars}")
    return value


def sequence(name: str, value: object, max_len: int) -> list:
    if isinstance(value, (str, bytes, bytearray, dict)) or not isinstance(value, Iterable):
        raise ProtocolError("malformed", f"{name} must be a sequence, got {type(value).__name__}")
    items = []
    for item in value:
        items.append(item)
        if len(items) > max_len:
            raise ProtocolError("too_large", f"{name} has more than {max_len} items")
    return items


def id_set(
    name: str, value: object, n_robots: int = MAX_ROBOTS, exclude: int | None = None
) -> tuple[int, ...]:
    """Distinct robot ids, returned sorted."""
    ids = [robot_id(f"{name}[]", item, n_robots) for item in sequence(name, value, MAX_ROBOTS)]
    if len(set(ids)) != len(ids):
        raise ProtocolError("bad_value", f"{name} has repeated ids: {sorted(ids)}")
    if exclude is not None and exclude in ids:
        raise ProtocolError("bad_value", f"{name} contains the robot itself ({exclude})")
    return tuple(sorted(ids))


def pair_set(
    name: str, value: object, n_robots: int = MAX_ROBOTS, ordered: bool = True
) -> tuple[tuple[int, int], ...]:
    """Distinct pairs (i, j), i != j, returned sorted. `ordered`: each pair must already have i <
    j."""
    max_pairs = MAX_ROBOTS * (MAX_ROBOTS - 1) // 2
    pairs = []
    for item in sequence(name, value, max_pairs):
        ends = sequence(f"{name}[]", item, 3)
        if len(ends) != 2:
            raise ProtocolError("malformed", f"{name}: each pair must have 2 ids, got {len(ends)}")
        i, j = (robot_id(f"{name}[][]", end, n_robots) for end in ends)
        if i == j or (ordered and i > j):
            rule = "i < j" if ordered else "i != j"
            raise ProtocolError("bad_value", f"{name}: pair ({i}, {j}) breaks {rule}")
        pairs.append((min(i, j), max(i, j)))
    if len(set(pairs)) != len(pairs):
        raise ProtocolError("bad_value", f"{name} has repeated pairs")
    return tuple(sorted(pairs))


def groups(name: str, value: object, n_robots: int = MAX_ROBOTS) -> tuple[tuple[int, ...], ...]:
    """Disjoint non-empty id groups, each sorted, sorted by first id."""
    result = [id_set(f"{name}[]", group, n_robots) for group in sequence(name, value, MAX_ROBOTS)]
    if any(len(group) == 0 for group in result):
        raise ProtocolError("bad_value", f"{name} has an empty group")
    members = [i for group in result for i in group]
    if len(set(members)) != len(members):
        raise ProtocolError("bad_value", f"{name}: groups overlap")
    return tuple(sorted(result))


def frozen_array(name: str, value: object, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a read-only array of `dtype` and `shape` (None = any length)."""
    try:
        array = np.asarray(value)
    except (ValueError, TypeError) as error:
        raise ProtocolError("malformed", f"{name} is not an array: {error}") from None
    want = np.dtype(dtype)
    kinds = "u" if want.kind == "u" else "fiu"
    if array.dtype.kind not in kinds or (want.kind == "u" and array.dtype != want):
        raise ProtocolError("malformed", f"{name} must be {want.name}, got dtype {array.dtype}")
    if array.ndim != len(shape) or any(
        s is not None and s != n for s, n in zip(shape, array.shape)
    ):
        raise ProtocolError("bad_value", f"{name} must have shape {shape}, got {array.shape}")
    if array.dtype != want or array.flags.writeable:
        array = array.astype(want, copy=True)
        array.setflags(write=False)
    if want.kind == "f" and not np.isfinite(array).all():
        raise ProtocolError("bad_value", f"{name} has NaN or inf")
    return array


def probabilities(name: str, value: object) -> np.ndarray:
    """A read-only float64 probability vector: length in [1, MAX_CLASSES], >= 0, sums to 1."""
    probs = frozen_array(name, value, "float64", (None,))
    if not 1 <= probs.size <= MAX_CLASSES:
        reason = "too_large" if probs.size > MAX_CLASSES else "bad_value"
        raise ProtocolError(reason, f"{name} has {probs.size} classes, allowed 1..{MAX_CLASSES}")
    if (probs < 0.0).any():
        raise ProtocolError("bad_value", f"{name} has negative probabilities")
    total = float(probs.sum())
    if abs(total - 1.0) > PROBABILITY_SUM_TOLERANCE:
        raise ProtocolError(
            "bad_value", f"{name} sums to {total!r}, not 1 (atol {PROBABILITY_SUM_TOLERANCE})"
        )
    return probs


def counters(name: str, value: object, max_items: int) -> dict[str, int]:
    """str -> int >= 0 counters, names ``[a-z][a-z0-9_.]{0,47}``, returned sorted by name."""
    if not isinstance(value, dict):
        raise ProtocolError("malformed", f"{name} must be a dict, got {type(value).__name__}")
    if len(value) > max_items:
        raise ProtocolError("too_large", f"{name} has {len(value)} entries, more than {max_items}")
    result = {}
    for key in sorted(value, key=str):
        if type(key) is not str or _COUNTER_NAME.fullmatch(key) is None:
            raise ProtocolError("bad_value", f"{name}: bad counter name {key!r}")
        result[key] = integer(f"{name}[{key!r}]", value[key], 0, 2**63)
    return result


def belief(name: str, value: object) -> np.ndarray | None:
    """A gossip belief summary, None or a read-only float64 (BELIEF_FLOATS,) vector
    [x_m, y_m, cov_xx, cov_xy, cov_yx, cov_yy, confidence]: finite, |x|, |y| <= MAX_BELIEF_ABS_M,
    covariance
    symmetric and positive semi-definite with variances <= MAX_BELIEF_VARIANCE_M2, confidence in [0,
    1].
    Every failure is ProtocolError('bad_belief')."""
    if value is None:
        return None
    try:
        array = frozen_array(name, value, "float64", (BELIEF_FLOATS,))
    except ProtocolError as error:
        raise ProtocolError("bad_belief", error.message) from None
    x, y, cxx, cxy, cyx, cyy, confidence = (float(v) for v in array)
    if max(abs(x), abs(y)) > MAX_BELIEF_ABS_M:
        raise ProtocolError("bad_belief", f"{name}: position ({x}, {y}) is absurd")
    if cxy != cyx:
        raise ProtocolError("bad_belief", f"{name}: covariance is not symmetric ({cxy} != {cyx})")
    if cxx < 0.0 or cyy < 0.0 or cxx * cyy - cxy * cxy < -1e-12 * max(1.0, cxx * cyy):
        raise ProtocolError("bad_belief", f"{name}: covariance is not positive semi-definite")
    if max(cxx, cyy) > MAX_BELIEF_VARIANCE_M2:
        raise ProtocolError("bad_belief", f"{name}: variance over {MAX_BELIEF_VARIANCE_M2} m^2")
    if not 0.0 <= confidence <= 1.0:
        raise ProtocolError("bad_belief", f"{name}: confidence {confidence} not in [0, 1]")
    return array
