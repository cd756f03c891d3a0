"""Wire message types. Frozen dataclasses that validate (and normalise) their fields on
construction.

Construction checks everything a message can check alone and raises `ProtocolError`; `check_limits`
adds what the receiver expects (its swarm, n_robots, n_classes, size caps). Arrays are read-only
numpy
arrays (float64 vectors, uint8 image). Id sets and pair sets are stored sorted. Equality compares
array contents.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from protocol import validation as check
from protocol.errors import ProtocolError
from protocol.ids import check_swarm_id
from protocol.limits import (
    MAX_COUNTERS,
    MAX_IMAGE_SIDE_PX,
    MAX_ROBOTS,
    MAX_ROUND,
    MAX_SNAPSHOT_PARTICLES,
    Limits,
)

SCHEMA_VERSION = 2  # 2: gossip entries carry an optional belief summary; EstimateMsg has a status


class _Message:
    """Common behaviour: array-aware equality, limit checks shared by all kinds."""

    KIND: ClassVar[str]
    swarm_id: str

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _same(getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self)
        )

    __hash__ = None  # holds arrays: not hashable

    def __reduce__(self):
        """Pickle (and deepcopy) by re-running the validating constructor."""
        values = tuple(getattr(self, f.name) for f in dataclasses.fields(self))
        return type(self), tuple(
            dict(v) if isinstance(v, types.MappingProxyType) else v for v in values
        )

    def _set(self, name: str, value: object) -> None:
        object.__setattr__(self, name, value)

    def check_limits(self, limits: Limits) -> None:
        """Raise ProtocolError if this message is not what a receiver with `limits` accepts."""
        if limits.swarm_id is not None and self.swarm_id != limits.swarm_id:
            raise ProtocolError(
                "wrong_swarm",
                f"{self.KIND} of swarm {self.swarm_id!r}, expected {limits.swarm_id!r}",
            )
        n_robots = MAX_ROBOTS if limits.n_robots is None else limits.n_robots
        for name, ids in self._robot_ids():
            for robot_id in ids:
                if robot_id >= n_robots:
                    raise ProtocolError(
                        "id_out_of_range",
                        f"{self.KIND}.{name}: id {robot_id} not in [0, {n_robots})",
                    )
        if limits.n_classes is not None:
            for name, probs in self._prob_vectors():
                if probs.size != limits.n_classes:
                    raise ProtocolError(
                        "bad_value",
                        f"{self.KIND}.{name} has {probs.size} classes, expected {limits.n_classes}",
                    )

    def _robot_ids(self) -> list[tuple[str, tuple[int, ...]]]:
        return []

    def _prob_vectors(self) -> list[tuple[str, np.ndarray]]:
        return []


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


def _pair_ids(pairs: tuple[tuple[int, int], ...]) -> tuple[int, ...]:
    return tuple(i for pair in pairs for i in pair)


@dataclass(frozen=True, eq=False)
class SensorFrame(_Message):
    """World -> robot `robot_id` at step k: camera image, odometry (eq 1 inputs), magnetometer yaw,
    radio neighbours."""

    KIND: ClassVar[str] = "frame"
    swarm_id: str
    step: int
    time_s: float
    robot_id: int
    image: np.ndarray  # (H, W, 3) uint8, H and W in [1, 256]
    odometry_v_mps: float
    odometry_eta_radps: float
    yaw_rad: float  # measured yaw phi_i, wrapped to [-pi, pi]
    neighbours: tuple[int, ...]  # sorted, excludes robot_id

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        self._set("step", check.step("step", self.step))
        self._set("time_s", check.real("time_s", self.time_s, 0.0))
        self._set("robot_id", check.robot_id("robot_id", self.robot_id))
        image = check.frozen_array("image", self.image, "uint8", (None, None, 3))
        height_px, width_px = image.shape[:2]
        if not (1 <= height_px <= MAX_IMAGE_SIDE_PX and 1 <= width_px <= MAX_IMAGE_SIDE_PX):
            reason = "bad_value" if min(height_px, width_px) < 1 else "too_large"
            raise ProtocolError(
                reason, f"image is {height_px}x{width_px}, allowed 1..{MAX_IMAGE_SIDE_PX} per side"
            )
        self._set("image", image)
        self._set("odometry_v_mps", check.real("odometry_v_mps", self.odometry_v_mps))
        self._set("odometry_eta_radps", check.real("odometry_eta_radps", self.odometry_eta_radps))
        self._set("yaw_rad", check.yaw("yaw_rad", self.yaw_rad))
        self._set("neighbours", check.id_set("neighbours", self.neighbours, exclude=self.robot_id))

    def check_limits(self, limits: Limits) -> None:
        super().check_limits(limits)
        if max(self.image.shape[:2]) > limits.max_image_side_px:
            raise ProtocolError(
                "too_large",
                f"image {self.image.shape[:2]} over {limits.max_image_side_px} px per side",
            )

    def _robot_ids(self):
        return [("robot_id", (self.robot_id,)), ("neighbours", self.neighbours)]


@dataclass(frozen=True, eq=False)
class GossipEntryWire(_Message):
    """One S_i^j of eq (3): owner i's probability vector p(z_i|O^i), its yaw phi_i and relay counter
    r_i^j.

    `belief` (fusion mode "coop"): owner i's belief summary, None or (7,) float64
    [x_m, y_m, cov_xx, cov_xy, cov_yx, cov_yy, confidence] (validation.belief; 'bad_belief' if NaN,
    absurd, off the receiver's map, covariance negative or not symmetric, confidence outside [0,
    1]).
    """

    owner: int
    hops: int  # r_i^j: relay counter, in [0, MAX_ROBOTS]
    yaw_rad: float  # phi_i, wrapped to [-pi, pi]
    probs: np.ndarray  # (C,) float64, >= 0, sums to 1
    belief: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._set("owner", check.robot_id("owner", self.owner))
        self._set("hops", check.integer("hops", self.hops, 0, MAX_ROBOTS + 1))
        self._set("yaw_rad", check.yaw("yaw_rad", self.yaw_rad))
        self._set("probs", check.probabilities("probs", self.probs))
        self._set("belief", check.belief("belief", self.belief))


@dataclass(frozen=True, eq=False)
class GossipWire(_Message):
    """Robot `sender` -> its neighbours: the entries it relays in gossip `round` of `step`.

    `done`: the sender has nothing new to relay this step. Owners are distinct; every entry has the
    same number of classes.
    """

    KIND: ClassVar[str] = "gossip"
    swarm_id: str
    step: int
    round: int
    sender: int
    done: bool
    entries: tuple[GossipEntryWire, ...]

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        self._set("step", check.step("step", self.step))
        self._set("round", check.integer("round", self.round, 0, MAX_ROUND))
        self._set("sender", check.robot_id("sender", self.sender))
        self._set("done", check.boolean("done", self.done))
        entries = tuple(check.sequence("entries", self.entries, MAX_ROBOTS))
        if not all(type(entry) is GossipEntryWire for entry in entries):
            raise ProtocolError("malformed", "entries must be GossipEntryWire")
        owners = [entry.owner for entry in entries]
        if len(set(owners)) != len(owners):
            raise ProtocolError("bad_value", f"entries have repeated owners: {sorted(owners)}")
        if len({entry.probs.size for entry in entries}) > 1:
            raise ProtocolError(
                "bad_value", "entries have probability vectors of different lengths"
            )
        self._set("entries", entries)

    def check_limits(self, limits: Limits) -> None:
        if len(self.entries) > limits.max_entries:
            raise ProtocolError(
                "too_large", f"{len(self.entries)} entries, more than {limits.max_entries}"
            )
        super().check_limits(limits)
        n_robots = MAX_ROBOTS if limits.n_robots is None else limits.n_robots
        for entry in self.entries:
            if entry.hops > n_robots:
                raise ProtocolError(
                    "bad_value",
                    f"entry of owner {entry.owner}: hops {entry.hops} > n_robots {n_robots}",
                )
            if entry.belief is not None and limits.map_bounds is not None:
                xmin, ymin, xmax, ymax = limits.map_bounds
                x, y = float(entry.belief[0]), float(entry.belief[1])
                if not (xmin <= x <= xmax and ymin <= y <= ymax):
                    raise ProtocolError(
                        "bad_belief",
                        f"entry of owner {entry.owner}: belief ({x}, {y}) is off the map",
                    )

    def _robot_ids(self):
        return [
            ("sender", (self.sender,)),
            ("entries.owner", tuple(entry.owner for entry in self.entries)),
        ]

    def _prob_vectors(self):
        return [(f"entries[{k}].probs", entry.probs) for k, entry in enumerate(self.entries)]


@dataclass(frozen=True, eq=False)
class GraphUpdate(_Message):
    """World -> all at step k: the comm graph in force (after link overrides) and the live
    robots."""

    KIND: ClassVar[str] = "graph"
    swarm_id: str
    step: int
    n_robots: int
    edges: tuple[tuple[int, int], ...]  # (i, j), i < j, both alive; sorted
    alive: tuple[int, ...]  # sorted

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        self._set("step", check.step("step", self.step))
        n_robots = check.integer("n_robots", self.n_robots, 1, MAX_ROBOTS + 1)
        self._set("n_robots", n_robots)
        alive = check.id_set("alive", self.alive, n_robots)
        self._set("alive", alive)
        edges = check.pair_set("edges", self.edges, n_robots, ordered=True)
        dead = sorted(set(_pair_ids(edges)) - set(alive))
        if dead:
            raise ProtocolError("bad_value", f"edges touch robots that are not alive: {dead}")
        self._set("edges", edges)

    def check_limits(self, limits: Limits) -> None:
        super().check_limits(limits)
        if limits.n_robots is not None and self.n_robots != limits.n_robots:
            raise ProtocolError(
                "bad_value", f"graph has n_robots {self.n_robots}, expected {limits.n_robots}"
            )

    def _robot_ids(self):
        return [("alive", self.alive)]


@dataclass(frozen=True, eq=False)
class EstimateMsg(_Message):
    """Robot -> world/recorder: the robot's estimate for step k (eq 21). Also its "step k done"
    report."""

    KIND: ClassVar[str] = "estimate"
    swarm_id: str
    step: int
    robot_id: int
    pose: np.ndarray  # (3,) x_m, y_m, yaw_rad (yaw wrapped)
    covariance: np.ndarray  # (3, 3) symmetric, diagonal >= 0
    fused_probs: np.ndarray  # (C,) p(O^i | Z_Phi), eq (16)
    fused_owners: tuple[int, ...]  # robots whose measurements were fused; sorted (may be empty)
    counters: Mapping[str, int]  # e.g. gossip_rounds, drop_malformed; read-only, sorted by name
    own_probs: np.ndarray  # (C,) the robot's own classifier output p(z_i | O^i)
    particles: np.ndarray | None = (
        None  # optional (N, 3) snapshot x_m, y_m, yaw_rad, N <= MAX_SNAPSHOT_PARTICLES
    )
    status: str = "tracking"  # one of STATUSES (agent/recovery.py)

    STATUSES: ClassVar[tuple[str, ...]] = ("global", "tracking", "lost")

    def __post_init__(self) -> None:
        if check.text("status", self.status) not in self.STATUSES:
            raise ProtocolError("bad_value", f"status {self.status!r} not in {self.STATUSES}")
        check_swarm_id(self.swarm_id)
        self._set("step", check.step("step", self.step))
        self._set("robot_id", check.robot_id("robot_id", self.robot_id))
        pose = check.frozen_array("pose", self.pose, "float64", (3,))
        check.yaw("pose[2]", float(pose[2]))
        self._set("pose", pose)
        covariance = check.frozen_array("covariance", self.covariance, "float64", (3, 3))
        scale = max(1.0, float(np.abs(covariance).max()))
        if not np.allclose(covariance, covariance.T, rtol=0.0, atol=1e-9 * scale):
            raise ProtocolError("bad_value", "covariance is not symmetric")
        if (np.diag(covariance) < 0.0).any():
            raise ProtocolError("bad_value", "covariance has a negative variance")
        self._set("covariance", covariance)
        self._set("fused_probs", check.probabilities("fused_probs", self.fused_probs))
        self._set("fused_owners", check.id_set("fused_owners", self.fused_owners))
        self._set(
            "counters",
            types.MappingProxyType(check.counters("counters", self.counters, MAX_COUNTERS)),
        )
        own_probs = check.probabilities("own_probs", self.own_probs)
        if own_probs.size != self.fused_probs.size:
            raise ProtocolError(
                "bad_value",
                f"own_probs has {own_probs.size} classes, fused_probs {self.fused_probs.size}",
            )
        self._set("own_probs", own_probs)
        if self.particles is not None:
            particles = check.frozen_array("particles", self.particles, "float64", (None, 3))
            if not 1 <= len(particles) <= MAX_SNAPSHOT_PARTICLES:
                reason = "too_large" if len(particles) > MAX_SNAPSHOT_PARTICLES else "bad_value"
                raise ProtocolError(
                    reason,
                    f"particles has {len(particles)} rows, allowed 1..{MAX_SNAPSHOT_PARTICLES}",
                )
            self._set("particles", particles)

    def _robot_ids(self):
        return [("robot_id", (self.robot_id,)), ("fused_owners", self.fused_owners)]

    def _prob_vectors(self):
        return [("fused_probs", self.fused_probs), ("own_probs", self.own_probs)]


@dataclass(frozen=True, eq=False)
class WorldControl(_Message):
    """World -> robots: `stop` (run finished) or `abort` (error, `reason` says why) after `step`."""

    KIND: ClassVar[str] = "world_control"
    ACTIONS: ClassVar[tuple[str, ...]] = ("stop", "abort")
    swarm_id: str
    step: int
    action: str
    reason: str = ""

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        self._set("step", check.step("step", self.step))
        if check.text("action", self.action) not in self.ACTIONS:
            raise ProtocolError("bad_value", f"action {self.action!r} not in {self.ACTIONS}")
        self._set("reason", check.text("reason", self.reason))


@dataclass(frozen=True, eq=False)
class LinkCommand(_Message):
    """CLI -> world (query on control/link). Pairs are normalised to i < j and sorted.

    cut / restore: `pairs` (>= 1), no groups. partition: `groups` (>= 1 disjoint; robots in no group
    form one more group, "the rest"), no pairs. heal (drop every override) / list (change nothing):
    neither.
    `at_step`: the world step the command applies from (>= 1); None = the world's next step. The
    world
    rejects a step it has already made. `list` takes no `at_step`.
    """

    KIND: ClassVar[str] = "link_command"
    ACTIONS: ClassVar[tuple[str, ...]] = ("cut", "restore", "partition", "heal", "list")
    swarm_id: str
    action: str
    pairs: tuple[tuple[int, int], ...] = ()
    groups: tuple[tuple[int, ...], ...] = ()
    at_step: int | None = None

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        if check.text("action", self.action) not in self.ACTIONS:
            raise ProtocolError("bad_value", f"action {self.action!r} not in {self.ACTIONS}")
        pairs = check.pair_set("pairs", self.pairs, ordered=False)
        groups = check.groups("groups", self.groups)
        wants_pairs = self.action in ("cut", "restore")
        if wants_pairs != bool(pairs) or (self.action == "partition") != bool(groups):
            raise ProtocolError("bad_value", f"{self.action!r} needs {_ARGUMENTS[self.action]}")
        if self.at_step is not None:
            if self.action == "list":
                raise ProtocolError("bad_value", "'list' takes no at_step (it changes nothing)")
            at_step = check.step("at_step", self.at_step)
            if at_step < 1:
                raise ProtocolError(
                    "bad_value", "at_step must be >= 1 (step 0's graph is made before any command)"
                )
            self._set("at_step", at_step)
        self._set("pairs", pairs)
        self._set("groups", groups)

    def _robot_ids(self):
        return [
            ("pairs", _pair_ids(self.pairs)),
            ("groups", tuple(i for g in self.groups for i in g)),
        ]


_ARGUMENTS = {
    "cut": "pairs and no groups",
    "restore": "pairs and no groups",
    "partition": "groups and no pairs",
    "heal": "no pairs and no groups",
    "list": "no pairs and no groups",
}


@dataclass(frozen=True, eq=False)
class LinkReply(_Message):
    """World -> CLI: outcome of a LinkCommand and the link state after it.

    `edges`: the comm graph in force now; `components`: its connected components (sorted);
    `cut_pairs` / `partition_groups`: the overrides in force at `applies_from_step` (commands
    scheduled up to it included; the groups include "the rest"); `applies_from_step`: the step
    the command applies from (for `list`, and a rejection: the world's next step).
    """

    KIND: ClassVar[str] = "link_reply"
    swarm_id: str
    ok: bool
    message: str
    edges: tuple[tuple[int, int], ...] = ()
    components: tuple[tuple[int, ...], ...] = ()
    cut_pairs: tuple[tuple[int, int], ...] = ()
    partition_groups: tuple[tuple[int, ...], ...] = ()
    applies_from_step: int = 0

    def __post_init__(self) -> None:
        check_swarm_id(self.swarm_id)
        self._set("ok", check.boolean("ok", self.ok))
        self._set("message", check.text("message", self.message))
        self._set("edges", check.pair_set("edges", self.edges, ordered=True))
        self._set("components", check.groups("components", self.components))
        self._set("cut_pairs", check.pair_set("cut_pairs", self.cut_pairs, ordered=True))
        self._set("partition_groups", check.groups("partition_groups", self.partition_groups))
        self._set("applies_from_step", check.step("applies_from_step", self.applies_from_step))

    def _robot_ids(self):
        return [
            ("edges", _pair_ids(self.edges)),
            ("components", tuple(i for g in self.components for i in g)),
            ("cut_pairs", _pair_ids(self.cut_pairs)),
            ("partition_groups", tuple(i for g in self.partition_groups for i in g)),
        ]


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
