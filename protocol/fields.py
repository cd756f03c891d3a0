"""The kinds of field a wire message is declared with (protocol/messages.py).

A message field is declared once, as ``name: Annotated[type, FieldKind(...)]``; its kind knows
everything the protocol does with it:

- ``wire``: its msgpack type, checked exactly on decode (bool is not int, int is not float):
  "int" | "float" | "str" | "bool" | "bin" | "bin?" (bin or nil) | "int?" (int or nil) |
  ("list", T) | ("map", T) (str keys) | dict (a record with exactly these fields);
- ``check(name, value, msg)``: the construction check (the rules of world.checks); it returns the
  normalised value (ids sorted, arrays read-only) and may read fields declared before it on `msg`;
- ``put`` / ``take``: the value to / from the wire map (vectors as little-endian float64 bytes,
  decoded in place with ``np.frombuffer``); ``take`` also applies the decode-only caps of `Limits`;
- ``robot_ids`` / ``probs`` / ``check_limits``: what `Limits` checks on a received message;
- ``column``: ``take``, ``check`` and ``check_limits`` of one field over many records at once (a
  gossip message's entries, `Records`), or None: then each record goes the usual way, which says
  what is wrong;
- ``doc``: the field's type in protocol/README.md's table.

Checks raise world.checks.CheckError; the message turns it into a ProtocolError with the same
reason (check_swarm_id raises a ProtocolError itself).
"""

from __future__ import annotations

import functools
import math
import re
import types

import numpy as np

from protocol.ids import check_swarm_id
from protocol.limits import (
    ANGLE_ATOL_RAD,
    MAX_CLASSES,
    MAX_COUNTERS,
    MAX_IMAGE_SIDE_PX,
    MAX_ROBOTS,
    MAX_STEP,
    MAX_TEXT_CHARS,
    Limits,
)
from world import checks
from world.checks import BELIEF_FLOATS, CheckError

_MAX_PAIRS = MAX_ROBOTS * (MAX_ROBOTS - 1) // 2
_COUNTER_NAME = re.compile(r"[a-z][a-z0-9_.]{0,47}")


class FieldKind:
    """A scalar field carried as itself (the base of every kind)."""

    wire: object = "int"
    doc: str = ""
    probs = False  # a probability vector: its length is checked against Limits.n_classes
    plain = True  # carried as it is stored (put/take not overridden): encode skips the call
    limited = False  # has robot ids or limit checks (robot_ids/check_limits overridden)

    def check(self, name: str, value: object, msg: object) -> object:
        return value

    def put(self, wire: dict, name: str, value: object) -> None:
        wire[name] = value

    def take(self, name: str, fields: dict, limits: Limits) -> object:
        return fields[name]

    def wire_types(self, name: str) -> dict[str, object]:
        return {name: self.wire}

    def robot_ids(self, value: object) -> tuple[int, ...]:
        return ()

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        cls.plain = cls.put is FieldKind.put and cls.take is FieldKind.take
        cls.limited = (
            cls.robot_ids is not FieldKind.robot_ids
            or cls.check_limits is not FieldKind.check_limits
        )

    def check_limits(self, name: str, value: object, limits: Limits, msg: object) -> None:
        return None

    def column(self, name: str, values: list, limits: Limits) -> list | None:
        """The checked values of this field in many records (`values`: their wire values, of the
        wire type already), when every one passes `take`, `check` and `check_limits`; None when
        one may not, or when this kind has no such path. The same verdicts in a few list or numpy
        operations instead of a dozen calls per record."""
        return None

    def _mirrors(self, kind: type) -> bool:
        """This kind checks exactly as `kind` does (a subclass that changes a rule has no column
        path of `kind`'s)."""
        return _same_rules(type(self), kind)


@functools.cache
def _same_rules(mine: type, kind: type) -> bool:
    return all(
        getattr(mine, method) is getattr(kind, method)
        for method in ("check", "take", "check_limits", "robot_ids")
    )


class SwarmId(FieldKind):
    wire, doc = "str", "str `[a-z0-9_-]{1,32}`"

    def check(self, name, value, msg):
        return check_swarm_id(value)


class Int(FieldKind):
    """An int in [low, high)."""

    def __init__(self, low: int, high: int, doc: str | None = None) -> None:
        self.low, self.high = low, high
        self.doc = doc or f"int in [{low}, {_power(high)})"

    def check(self, name, value, msg):
        return checks.integer(name, value, self.low, self.high)


class Step(Int):
    """A step index k in [0, MAX_STEP); `low` 1 for a step some command applies from."""

    def __init__(self, low: int = 0) -> None:
        super().__init__(low, MAX_STEP)


class RobotId(FieldKind):
    """One robot id in [0, MAX_ROBOTS) (Limits: [0, n_robots))."""

    doc = "robot id"

    def check(self, name, value, msg):
        return checks.robot_id(name, value, MAX_ROBOTS)

    def robot_ids(self, value):
        return (value,)

    def column(self, name, values, limits):
        if not values or not self._mirrors(RobotId):
            return None
        return values if min(values) >= 0 and max(values) < limits.robots else None


class Real(FieldKind):
    """A finite float in [low, high] (None: unbounded)."""

    wire = "float"

    def __init__(self, low: float | None = None, high: float | None = None, doc: str = "") -> None:
        self.low, self.high = low, high
        self.doc = doc or (
            "float" if low is None and high is None else f"float in [{low}, {high or 'inf'}]"
        )

    def check(self, name, value, msg):
        return checks.real(name, value, self.low, self.high)

    def column(self, name, values, limits):
        # a finite sum: every value is finite (an overflowing sum goes the usual way)
        if not values or not self._mirrors(Real) or not math.isfinite(sum(values)):
            return None
        if (self.low is not None and min(values) < self.low) or (
            self.high is not None and max(values) > self.high
        ):
            return None
        return values


class Yaw(Real):
    """A yaw [rad] wrapped to [-pi, pi] (1e-9 rad of slack for rounding)."""

    def __init__(self) -> None:
        super().__init__(-math.pi - ANGLE_ATOL_RAD, math.pi + ANGLE_ATOL_RAD, "float in [-pi, pi]")


_YAW = Yaw()


class Bool(FieldKind):
    wire, doc = "bool", "bool"

    def check(self, name, value, msg):
        return checks.boolean(name, value)


class Text(FieldKind):
    """Free text of at most MAX_TEXT_CHARS characters, or one of `allowed`."""

    wire = "str"

    def __init__(self, allowed: tuple[str, ...] | None = None) -> None:
        self.allowed = allowed
        self.doc = (
            f"str, <= {MAX_TEXT_CHARS} chars" if allowed is None else "one of " + ", ".join(allowed)
        )

    def check(self, name, value, msg):
        value = checks.text(name, value, MAX_TEXT_CHARS)
        return value if self.allowed is None else checks.one_of(name, value, self.allowed)


def _n_robots(msg: object, field: str | None) -> int:
    return MAX_ROBOTS if field is None else getattr(msg, field)


class Ids(FieldKind):
    """Distinct robot ids, stored sorted; `exclude` / `n_robots`: name an earlier field holding the
    one id that must not be in the set / the id bound."""

    wire = ("list", "int")

    def __init__(self, exclude: str | None = None, n_robots: str | None = None) -> None:
        self.exclude, self.n_robots = exclude, n_robots
        self.doc = "ids, sorted" + (f", without `{exclude}`" if exclude else "")

    def check(self, name, value, msg):
        exclude = None if self.exclude is None else getattr(msg, self.exclude)
        return checks.id_set(name, value, _n_robots(msg, self.n_robots), MAX_ROBOTS, exclude)

    def put(self, wire, name, value):
        wire[name] = list(value)

    def robot_ids(self, value):
        return value


class Pairs(FieldKind):
    """Distinct id pairs (i, j), i != j, stored sorted with i < j (`ordered`: must be sent so)."""

    wire = ("list", ("list", "int"))

    def __init__(self, ordered: bool = True, n_robots: str | None = None) -> None:
        self.ordered, self.n_robots = ordered, n_robots
        self.doc = "id pairs (i, j), " + (
            "i < j, sorted" if ordered else "i != j (stored i < j, sorted)"
        )

    def check(self, name, value, msg):
        n_robots = _n_robots(msg, self.n_robots)
        return checks.pair_set(name, value, n_robots, _MAX_PAIRS, self.ordered)

    def put(self, wire, name, value):
        wire[name] = [list(pair) for pair in value]

    def robot_ids(self, value):
        return tuple(i for pair in value for i in pair)


class Groups(Pairs):
    """Disjoint non-empty id groups, each sorted, sorted by first id."""

    def __init__(self) -> None:
        self.doc = "disjoint id groups, sorted"

    def check(self, name, value, msg):
        return checks.groups(name, value, MAX_ROBOTS, MAX_ROBOTS)


class Counters(FieldKind):
    """Named counters str -> int >= 0 (names ``[a-z][a-z0-9_.]{0,47}``), read-only, sorted."""

    wire, doc = ("map", "int"), f"dict[str, int >= 0], <= {MAX_COUNTERS}"

    def check(self, name, value, msg):
        if isinstance(value, types.MappingProxyType):
            value = dict(value)
        return types.MappingProxyType(checks.counters(name, value, MAX_COUNTERS, _COUNTER_NAME))

    def put(self, wire, name, value):
        wire[name] = dict(value)


def _f8(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _floats(name: str, data: bytes, max_count: int, exact: bool = False) -> np.ndarray:
    """float64 values read in place from `data`: at most `max_count`, or exactly that many."""
    if exact and len(data) != 8 * max_count:
        raise CheckError("bad_value", f"{name} has {len(data)} bytes, expected {max_count} float64")
    if len(data) % 8 != 0:
        raise CheckError("bad_value", f"{name}: {len(data)} bytes is not a whole number of float64")
    if len(data) // 8 > max_count:
        raise CheckError("too_large", f"{name}: {len(data) // 8} values, more than {max_count}")
    return np.frombuffer(data, dtype="<f8")


class Floats(FieldKind):
    """A float64 array of a fixed `shape`; `yaw_index`: that entry is a wrapped yaw."""

    wire = "bin"

    def __init__(self, shape: tuple[int, ...], yaw_index: int | None = None) -> None:
        self.shape, self.yaw_index = shape, yaw_index
        self.size = math.prod(shape)
        self.doc = f"{shape} float64" + (
            f", [{yaw_index}] in [-pi, pi]" if yaw_index is not None else ""
        )

    def check(self, name, value, msg):
        array = checks.frozen_array(name, value, "float64", self.shape)
        if self.yaw_index is not None:
            _YAW.check(f"{name}[{self.yaw_index}]", float(array[self.yaw_index]), msg)
        return array

    def put(self, wire, name, value):
        wire[name] = _f8(value)

    def take(self, name, fields, limits):
        return _floats(name, fields[name], self.size, exact=True).reshape(self.shape)


class Covariance(Floats):
    """A (n, n) covariance: symmetric (to 1e-9 relative), variances >= 0."""

    def __init__(self, size: int) -> None:
        super().__init__((size, size))
        self.doc = f"({size}, {size}) float64, symmetric"

    def check(self, name, value, msg):
        return checks.covariance(name, value, self.shape[0])


class Probs(FieldKind):
    """A (C,) probability vector, 1 <= C <= MAX_CLASSES (Limits: C == n_classes)."""

    wire, doc, probs = "bin", "(C,) float64, >= 0, sums to 1", True

    def check(self, name, value, msg):
        return checks.probabilities(name, value, MAX_CLASSES)

    def put(self, wire, name, value):
        wire[name] = _f8(value)

    def take(self, name, fields, limits):
        return _floats(name, fields[name], MAX_CLASSES)

    def check_limits(self, name, value, limits, msg):
        if limits.n_classes is not None and value.size != limits.n_classes:
            raise CheckError(
                "bad_value", f"{name} has {value.size} classes, expected {limits.n_classes}"
            )

    def column(self, name, values, limits):
        size = len(values[0]) if values and self._mirrors(Probs) else 0
        n_classes = size // 8
        if (
            size == 0
            or size % 8
            or n_classes > MAX_CLASSES
            or (limits.n_classes is not None and n_classes != limits.n_classes)
            or any(len(data) != size for data in values)
        ):
            return None
        table = np.frombuffer(b"".join(values), dtype="<f8").reshape(len(values), n_classes)
        return list(table) if checks.probability_rows_pass(table) else None


class _OptionalFloats(FieldKind):
    """A float64 array or None (nil): `check_array` and `read` see only the array."""

    wire = "bin?"

    def check(self, name, value, msg):
        return None if value is None else self.check_array(name, value)

    def put(self, wire, name, value):
        wire[name] = None if value is None else _f8(value)

    def take(self, name, fields, limits):
        data = fields[name]
        return None if data is None else self.read(name, data)

    def check_array(self, name: str, value: object) -> np.ndarray:
        raise NotImplementedError

    def read(self, name: str, data: bytes) -> np.ndarray:
        raise NotImplementedError


class Rows(_OptionalFloats):
    """An optional (N, 3) float64 array, 1 <= N <= `max_rows` rows, or None (nil)."""

    def __init__(self, max_rows: int) -> None:
        self.max_rows = max_rows
        self.doc = f"(N, 3) float64, N <= {max_rows}, or nil"

    def check_array(self, name, value):
        rows = checks.frozen_array(name, value, "float64", (None, 3))
        if not 1 <= len(rows) <= self.max_rows:
            reason = "too_large" if len(rows) > self.max_rows else "bad_value"
            raise CheckError(reason, f"{name} has {len(rows)} rows, allowed 1..{self.max_rows}")
        return rows

    def read(self, name, data):
        if len(data) % 24 != 0:
            raise CheckError(
                "bad_value", f"{name}: {len(data)} bytes is not a whole number of (x, y, yaw) rows"
            )
        return _floats(name, data, 3 * self.max_rows).reshape(-1, 3)


class Belief(_OptionalFloats):
    """A gossip entry's belief summary (fusion mode "coop"), None or (7,) float64
    [x_m, y_m, cov_xx, cov_xy, cov_yx, cov_yy, confidence]; any failure is 'bad_belief'
    (world.checks.belief; Limits.map_bounds: the position must be on the receiver's map)."""

    doc = "(7,) float64 or nil"

    def check_array(self, name, value):
        return checks.belief(name, value)

    def read(self, name, data):
        if len(data) != 8 * BELIEF_FLOATS:
            raise CheckError(
                "bad_belief", f"{name} has {len(data)} bytes, expected {BELIEF_FLOATS} float64"
            )
        return np.frombuffer(data, dtype="<f8")

    def check_limits(self, name, value, limits, msg):
        if value is not None and limits.map_bounds is not None:
            checks.on_map(name, value, limits.map_bounds)

    def column(self, name, values, limits):
        if not self._mirrors(Belief):
            return None
        given = [index for index, data in enumerate(values) if data is not None]
        column = [None] * len(values)
        if not given:
            return column
        if any(len(values[index]) != 8 * BELIEF_FLOATS for index in given):
            return None
        table = np.frombuffer(b"".join(values[index] for index in given), dtype="<f8")
        table = table.reshape(len(given), BELIEF_FLOATS)
        if not checks.beliefs_pass(table, limits.map_bounds):
            return None
        for index, row in zip(given, table):
            column[index] = row
        return column


class OptionalStep(Step):
    """A step, or None (nil)."""

    wire = "int?"

    def __init__(self, low: int = 0) -> None:
        super().__init__(low)
        self.doc += " or nil"

    def check(self, name, value, msg):
        return None if value is None else super().check(name, value, msg)


class Image(FieldKind):
    """An (H, W, 3) uint8 image, 1 <= H, W <= MAX_IMAGE_SIDE_PX (Limits: max_image_side_px); on
    the wire the raw bytes plus ``<name>_shape = [H, W]``."""

    wire = "bin"
    doc = f"(H, W, 3) uint8, H, W in [1, {MAX_IMAGE_SIDE_PX}] (and `image_shape` [H, W])"

    def check(self, name, value, msg):
        image = checks.frozen_array(name, value, "uint8", (None, None, 3))
        height_px, width_px = image.shape[:2]
        if not (1 <= height_px <= MAX_IMAGE_SIDE_PX and 1 <= width_px <= MAX_IMAGE_SIDE_PX):
            reason = "bad_value" if min(height_px, width_px) < 1 else "too_large"
            raise CheckError(
                reason, f"{name} is {height_px}x{width_px}, allowed 1..{MAX_IMAGE_SIDE_PX} per side"
            )
        return image

    def wire_types(self, name):
        return {name: "bin", f"{name}_shape": ("list", "int")}

    def put(self, wire, name, value):
        wire[name] = np.ascontiguousarray(value).tobytes()
        wire[f"{name}_shape"] = list(value.shape[:2])

    def take(self, name, fields, limits):
        shape = fields[f"{name}_shape"]
        if len(shape) != 2:
            raise CheckError("bad_value", f"{name}_shape must be [H, W], got {len(shape)} values")
        height_px, width_px = shape
        if not (height_px >= 1 and width_px >= 1):
            raise CheckError("bad_value", f"{name}_shape {shape} must be positive")
        if max(height_px, width_px) > limits.max_image_side_px:
            raise CheckError(
                "too_large",
                f"{name} {height_px}x{width_px} over {limits.max_image_side_px} px per side",
            )
        data = fields[name]
        if len(data) != height_px * width_px * 3:
            raise CheckError(
                "bad_value", f"{name} has {len(data)} bytes, H*W*3 = {height_px * width_px * 3}"
            )
        return np.frombuffer(data, dtype=np.uint8).reshape(height_px, width_px, 3)

    def check_limits(self, name, value, limits, msg):
        if max(value.shape[:2]) > limits.max_image_side_px:
            raise CheckError(
                "too_large", f"{name} {value.shape[:2]} over {limits.max_image_side_px} px per side"
            )


class Records(FieldKind):
    """A tuple of nested messages of class `cls` (at most MAX_ROBOTS; Limits: max_entries), with
    distinct `key` values and probability vectors of one length."""

    def __init__(self, cls: type, key: str) -> None:
        self.cls, self.key = cls, key
        self.wire = ("list", dict(cls.WIRE_TYPES))
        self.doc = f"list of `{cls.__name__}`, distinct `{key}`"

    def check(self, name, value, msg):
        records = tuple(checks.sequence(name, value, MAX_ROBOTS))
        if not all(type(record) is self.cls for record in records):
            raise CheckError("malformed", f"{name} must be {self.cls.__name__}")
        keys = [getattr(record, self.key) for record in records]
        if len(set(keys)) != len(keys):
            raise CheckError("bad_value", f"{name} have repeated {self.key}s: {sorted(keys)}")
        sizes = {getattr(r, p).size for r in records for p, kind in r.FIELDS if kind.probs}
        if len(sizes) > 1:
            raise CheckError("bad_value", f"{name} have probability vectors of different lengths")
        return records

    def put(self, wire, name, value):
        wire[name] = [record.to_wire() for record in value]

    def take(self, name, fields, limits):
        records = fields[name]
        if len(records) > limits.max_entries:
            raise CheckError("too_large", f"{len(records)} {name}, more than {limits.max_entries}")
        # field by field over all records when each passes (FieldKind.column), else one by one
        made = self.cls.many_from_wire(records, limits)
        return made if made is not None else tuple(self.cls.from_wire(r, limits) for r in records)

    def robot_ids(self, value):
        return tuple(i for record in value for i in record.robot_ids())

    def check_limits(self, name, value, limits, msg):
        if len(value) > limits.max_entries:
            raise CheckError("too_large", f"{len(value)} {name}, more than {limits.max_entries}")
        for index, record in enumerate(value):
            if not record.passed_limits(limits):
                record.check_fields(limits, f"{name}[{index}]")


def _power(value: int) -> str:
    """2**31 for 2147483648 (the README's way of writing the caps)."""
    exponent = value.bit_length() - 1
    return f"2**{exponent}" if value == 1 << exponent and exponent > 8 else str(value)
