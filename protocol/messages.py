"""Wire message types, each declared once: its fields, their types, shapes and bounds.

A message is a frozen dataclass whose every field is ``name: Annotated[type, FieldKind]``
(protocol/fields.py). The construction checks, the wire types, encode and decode
(protocol/codec.py), the receiver's limit checks and protocol/README.md's field table are all
derived from these declarations, walked once per class by `@message`; a rule between fields is the
class's `_check`.

Construction checks everything a message can check alone and raises `ProtocolError`; `check_limits`
adds what the receiver expects (its swarm, n_robots, n_classes, size caps). Arrays are read-only
numpy arrays (float64 vectors, uint8 image). Id sets and pair sets are stored sorted. Equality
compares array contents.
"""

import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import Annotated, ClassVar

import numpy as np

from protocol.errors import ProtocolError
from protocol.fields import (
    Belief,
    Bool,
    Counters,
    Covariance,
    FieldKind,
    Floats,
    Groups,
    Ids,
    Image,
    Int,
    OptionalStep,
    Pairs,
    Probs,
    Real,
    Records,
    RobotId,
    Rows,
    Step,
    SwarmId,
    Text,
    Yaw,
)
from protocol.limits import MAX_ROBOTS, MAX_ROUND, MAX_SNAPSHOT_PARTICLES, Limits
from world.checks import STATUSES, CheckError

SCHEMA_VERSION = 2  # 2: gossip entries carry an optional belief summary; EstimateMsg has a status


_PASSED_LIMITS = "_passed_limits"  # the Limits a record made by many_from_wire was checked with
# fewer records than this are checked one by one: the column checks' numpy calls cost more than
# they save (a gossip message keeping 1-3 entries decodes in ~120-200 us instead of ~230-290)
COLUMN_MIN_RECORDS = 4


class _Message:
    """Common behaviour, all derived from FIELDS: validation, wire form, limit checks, equality."""

    KIND: ClassVar[str]
    FIELDS: ClassVar[tuple[tuple[str, FieldKind], ...]]  # (name, kind) in declaration order
    WIRE_TYPES: ClassVar[dict[str, object]]  # wire name -> wire type (fields.FieldKind.wire)
    LIMITED: ClassVar[tuple[tuple[str, FieldKind], ...]]  # the FIELDS that Limits checks

    def __post_init__(self) -> None:
        try:
            for name, kind in self.FIELDS:
                object.__setattr__(self, name, kind.check(name, getattr(self, name), self))
            self._check()
        except CheckError as error:
            raise ProtocolError.of(error) from None

    def _check(self) -> None:
        """Rules between fields (the fields themselves are checked by their kinds)."""

    # ---- wire form (protocol/codec.py adds the schema/kind header and msgpack) -----------------
    def to_wire(self, wire: dict | None = None) -> dict:
        """The fields' wire map (added to `wire` when given: the codec puts its header first)."""
        wire = {} if wire is None else wire
        for name, kind in self.FIELDS:
            if kind.plain:
                wire[name] = getattr(self, name)
            else:
                kind.put(wire, name, getattr(self, name))
        return wire

    @classmethod
    def from_wire(cls, fields: dict, limits: Limits) -> typing.Self:
        """The message from wire fields whose types are already checked (WIRE_TYPES)."""
        try:
            values = {
                name: fields[name] if kind.plain else kind.take(name, fields, limits)
                for name, kind in cls.FIELDS
            }
        except CheckError as error:
            raise ProtocolError.of(error) from None
        return cls(**values)

    @classmethod
    def many_from_wire(cls, records: list[dict], limits: Limits) -> tuple | None:
        """Records of this class (a message's `Records` field) from their wire fields, checked
        field by field over all of them (FieldKind.column): what from_wire, the constructor and
        check_fields(limits) check, or None when any field may fail or has no such path -- then
        from_wire, record by record, says what is wrong -- and for fewer than COLUMN_MIN_RECORDS
        records (cheaper one by one)."""
        if cls._check is not _Message._check or len(records) < COLUMN_MIN_RECORDS:
            return None  # rules between fields are checked per record
        columns = []
        for name, kind in cls.FIELDS:
            column = kind.column(name, [record[name] for record in records], limits)
            if column is None:
                return None
            columns.append(column)
        names = [name for name, _ in cls.FIELDS]
        made = []
        for values in zip(*columns):
            msg = object.__new__(cls)  # every field checked above: no second pass
            msg.__dict__.update(zip(names, values))
            msg.__dict__[_PASSED_LIMITS] = limits
            made.append(msg)
        return tuple(made)

    def passed_limits(self, limits: Limits) -> bool:
        """This record was made by many_from_wire with these very `limits` (so check_fields with
        them would pass)."""
        return self.__dict__.get(_PASSED_LIMITS) is limits

    # ---- what a receiver checks ---------------------------------------------------------------
    def check_limits(self, limits: Limits) -> None:
        """Raise ProtocolError if this message is not what a receiver with `limits` accepts."""
        if limits.swarm_id is not None and self.swarm_id != limits.swarm_id:
            raise ProtocolError(
                "wrong_swarm",
                f"{self.KIND} of swarm {self.swarm_id!r}, expected {limits.swarm_id!r}",
            )
        try:
            self.check_fields(limits, self.KIND)
            self._check_limits(limits)
        except CheckError as error:
            raise ProtocolError.of(error) from None

    def check_fields(self, limits: Limits, where: str) -> None:
        n_robots = limits.robots
        for name, kind in self.LIMITED:
            value = getattr(self, name)
            for robot_id in kind.robot_ids(value):
                if robot_id >= n_robots:
                    raise CheckError(
                        "id_out_of_range", f"{where}.{name}: id {robot_id} not in [0, {n_robots})"
                    )
            kind.check_limits(f"{where}.{name}", value, limits, self)

    def _check_limits(self, limits: Limits) -> None:
        """Limit checks between fields."""

    def robot_ids(self) -> tuple[int, ...]:
        return tuple(i for name, kind in self.LIMITED for i in kind.robot_ids(getattr(self, name)))

    # ---- value semantics ----------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(_same(getattr(self, name), getattr(other, name)) for name, _ in self.FIELDS)

    __hash__ = None  # holds arrays: not hashable

    def __reduce__(self):
        """Pickle (and deepcopy) by re-running the validating constructor."""
        values = tuple(getattr(self, name) for name, _ in self.FIELDS)
        return type(self), tuple(
            dict(v) if isinstance(v, types.MappingProxyType) else v for v in values
        )


def message(cls: type) -> type:
    """Make `cls` a frozen dataclass and read its declaration: FIELDS, WIRE_TYPES, LIMITED."""
    cls = dataclass(frozen=True, eq=False)(cls)
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = []
    for field in dataclasses.fields(cls):
        kinds = [
            m for m in getattr(hints[field.name], "__metadata__", ()) if isinstance(m, FieldKind)
        ]
        if len(kinds) != 1:
            raise TypeError(
                f"{cls.__name__}.{field.name}: declare it as Annotated[type, FieldKind]"
            )
        fields.append((field.name, kinds[0]))
    cls.FIELDS = tuple(fields)
    cls.LIMITED = tuple((name, kind) for name, kind in fields if kind.limited)
    cls.WIRE_TYPES = {k: v for name, kind in fields for k, v in kind.wire_types(name).items()}
    return cls


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and bool(np.array_equal(a, b))
        )
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


class Hops(Int):
    """The relay counter r_i^j of eq (3), in [0, MAX_ROBOTS] (Limits: <= n_robots)."""

    def __init__(self) -> None:
        super().__init__(0, MAX_ROBOTS + 1, "int in [0, n_robots]")

    def check_limits(self, name, value, limits, msg):
        if value > limits.robots:
            raise CheckError("bad_value", f"{name}: hops {value} > n_robots {limits.robots}")

    def column(self, name, values, limits):
        if not values or not self._mirrors(Hops):
            return None
        return values if min(values) >= 0 and max(values) <= limits.robots else None


@message
class SensorFrame(_Message):
    """World -> robot `robot_id` at step k: camera image, odometry (eq 1 inputs), magnetometer yaw,
    radio neighbours."""

    KIND: ClassVar[str] = "frame"
    swarm_id: Annotated[str, SwarmId()]
    step: Annotated[int, Step()]
    time_s: Annotated[float, Real(0.0)]
    robot_id: Annotated[int, RobotId()]
    image: Annotated[np.ndarray, Image()]
    odometry_v_mps: Annotated[float, Real()]
    odometry_eta_radps: Annotated[float, Real()]
    yaw_rad: Annotated[float, Yaw()]  # measured yaw phi_i
    neighbours: Annotated[tuple[int, ...], Ids(exclude="robot_id")]


@message
class GossipEntryWire(_Message):
    """One S_i^j of eq (3): owner i's probability vector p(z_i|O^i), its yaw phi_i and relay counter
    r_i^j.

    `belief` (fusion mode "coop"): owner i's belief summary [x_m, y_m, cov_xx, cov_xy, cov_yx,
    cov_yy, confidence] (fields.Belief), or None.
    """

    owner: Annotated[int, RobotId()]
    hops: Annotated[int, Hops()]
    yaw_rad: Annotated[float, Yaw()]
    probs: Annotated[np.ndarray, Probs()]
    belief: Annotated[np.ndarray | None, Belief()] = None


@message
class GossipWire(_Message):
    """Robot `sender` -> its neighbours: the entries it relays in gossip `round` of `step`.

    `done`: the sender's last message of this step: it relays nothing after these entries (none
    after a quiet round; the last ones when it has heard the whole swarm or reached its horizon,
    agent/gossip.py). Owners are distinct; every entry has the same number of classes.
    """

    KIND: ClassVar[str] = "gossip"
    swarm_id: Annotated[str, SwarmId()]
    step: Annotated[int, Step()]
    round: Annotated[int, Int(0, MAX_ROUND)]
    sender: Annotated[int, RobotId()]
    done: Annotated[bool, Bool()]
    entries: Annotated[tuple[GossipEntryWire, ...], Records(GossipEntryWire, key="owner")]


@message
class GraphUpdate(_Message):
    """World -> all at step k: the comm graph in force (after link overrides) and the live
    robots."""

    KIND: ClassVar[str] = "graph"
    swarm_id: Annotated[str, SwarmId()]
    step: Annotated[int, Step()]
    n_robots: Annotated[int, Int(1, MAX_ROBOTS + 1, f"int in [1, {MAX_ROBOTS}]")]
    edges: Annotated[tuple[tuple[int, int], ...], Pairs(n_robots="n_robots")]  # both alive
    alive: Annotated[tuple[int, ...], Ids(n_robots="n_robots")]

    def _check(self) -> None:
        dead = sorted({i for pair in self.edges for i in pair} - set(self.alive))
        if dead:
            raise CheckError("bad_value", f"edges touch robots that are not alive: {dead}")

    def _check_limits(self, limits: Limits) -> None:
        if limits.n_robots is not None and self.n_robots != limits.n_robots:
            raise CheckError(
                "bad_value", f"graph has n_robots {self.n_robots}, expected {limits.n_robots}"
            )


@message
class EstimateMsg(_Message):
    """Robot -> world/recorder: the robot's estimate for step k (eq 21). Also its "step k done"
    report."""

    KIND: ClassVar[str] = "estimate"
    STATUSES: ClassVar[tuple[str, ...]] = STATUSES  # agent/recovery.py
    swarm_id: Annotated[str, SwarmId()]
    step: Annotated[int, Step()]
    robot_id: Annotated[int, RobotId()]
    pose: Annotated[np.ndarray, Floats((3,), yaw_index=2)]  # x_m, y_m, yaw_rad
    covariance: Annotated[np.ndarray, Covariance(3)]
    fused_probs: Annotated[np.ndarray, Probs()]  # p(O^i | Z_Phi), eq (16)
    fused_owners: Annotated[tuple[int, ...], Ids()]  # robots whose measurements were fused
    counters: Annotated[typing.Mapping[str, int], Counters()]  # gossip_rounds, drop_malformed, ...
    own_probs: Annotated[np.ndarray, Probs()]  # the robot's own classifier output p(z_i | O^i)
    # optional snapshot of the particles x_m, y_m, yaw_rad
    particles: Annotated[np.ndarray | None, Rows(MAX_SNAPSHOT_PARTICLES)] = None
    status: Annotated[str, Text(STATUSES)] = "tracking"

    def _check(self) -> None:
        if self.own_probs.size != self.fused_probs.size:
            raise CheckError(
                "bad_value",
                f"own_probs has {self.own_probs.size} classes, fused_probs {self.fused_probs.size}",
            )


@message
class WorldControl(_Message):
    """World -> robots: `stop` (run finished) or `abort` (error, `reason` says why) after `step`."""

    KIND: ClassVar[str] = "world_control"
    ACTIONS: ClassVar[tuple[str, ...]] = ("stop", "abort")
    swarm_id: Annotated[str, SwarmId()]
    step: Annotated[int, Step()]
    action: Annotated[str, Text(ACTIONS)]
    reason: Annotated[str, Text()] = ""


_ARGUMENTS = {
    "cut": "pairs and no groups",
    "restore": "pairs and no groups",
    "partition": "groups and no pairs",
    "heal": "no pairs and no groups",
    "list": "no pairs and no groups",
}


@message
class LinkCommand(_Message):
    """CLI -> world (query on control/link). Pairs are normalised to i < j and sorted.

    cut / restore: `pairs` (>= 1), no groups. partition: `groups` (>= 1 disjoint; robots in no group
    form one more group, "the rest"), no pairs. heal (drop every override) / list (change nothing):
    neither. `at_step`: the world step the command applies from (>= 1); None = the world's next
    step. The world rejects a step it has already made. `list` takes no `at_step`.
    """

    KIND: ClassVar[str] = "link_command"
    ACTIONS: ClassVar[tuple[str, ...]] = tuple(_ARGUMENTS)
    swarm_id: Annotated[str, SwarmId()]
    action: Annotated[str, Text(ACTIONS)]
    pairs: Annotated[tuple[tuple[int, int], ...], Pairs(ordered=False)] = ()
    groups: Annotated[tuple[tuple[int, ...], ...], Groups()] = ()
    at_step: Annotated[int | None, OptionalStep()] = None

    def _check(self) -> None:
        wants_pairs = self.action in ("cut", "restore")
        if wants_pairs != bool(self.pairs) or (self.action == "partition") != bool(self.groups):
            raise CheckError("bad_value", f"{self.action!r} needs {_ARGUMENTS[self.action]}")
        if self.at_step is not None:
            if self.action == "list":
                raise CheckError("bad_value", "'list' takes no at_step (it changes nothing)")
            if self.at_step < 1:
                raise CheckError(
                    "bad_value", "at_step must be >= 1 (step 0's graph is made before any command)"
                )


@message
class LinkReply(_Message):
    """World -> CLI: outcome of a LinkCommand and the link state after it.

    `edges`: the comm graph in force now; `components`: its connected components (sorted);
    `cut_pairs` / `partition_groups`: the overrides in force at `applies_from_step` (commands
    scheduled up to it included; the groups include "the rest"); `applies_from_step`: the step
    the command applies from (for `list`, and a rejection: the world's next step).
    """

    KIND: ClassVar[str] = "link_reply"
    swarm_id: Annotated[str, SwarmId()]
    ok: Annotated[bool, Bool()]
    message: Annotated[str, Text()]
    edges: Annotated[tuple[tuple[int, int], ...], Pairs()] = ()
    components: Annotated[tuple[tuple[int, ...], ...], Groups()] = ()
    cut_pairs: Annotated[tuple[tuple[int, int], ...], Pairs()] = ()
    partition_groups: Annotated[tuple[tuple[int, ...], ...], Groups()] = ()
    applies_from_step: Annotated[int, Step()] = 0


#: Top-level message classes by wire kind (GossipEntryWire is nested only).
MESSAGE_TYPES: dict[str, type[_Message]] = {
    cls.KIND: cls
    for cls in (
        SensorFrame,
        GossipWire,
        GraphUpdate,
        EstimateMsg,
        WorldControl,
        LinkCommand,
        LinkReply,
    )
}


def field_table() -> list[str]:
    """protocol/README.md's message table, one markdown row per class, from the declarations."""
    rows = ["| class (`kind`) | fields (in wire order) |", "|---|---|"]
    for cls in (*MESSAGE_TYPES.values(), GossipEntryWire):
        kind = f"`{cls.KIND}`" if hasattr(cls, "KIND") else "nested"
        fields = "; ".join(f"`{name}` {spec.doc}" for name, spec in cls.FIELDS)
        rows.append(f"| `{cls.__name__}` ({kind}) | {fields} |")
    return rows


__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "EstimateMsg",
    "GossipEntryWire",
    "GossipWire",
    "GraphUpdate",
    "LinkCommand",
    "LinkReply",
    "SensorFrame",
    "WorldControl",
]
