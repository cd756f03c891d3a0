"""msgpack codec: ``encode(msg) -> bytes`` and ``decode(kind, data, limits) -> msg``.

Wire form: one msgpack map ``{"schema": SCHEMA_VERSION, "kind": <KIND>, <field>: <value>, ...}``
with exactly the fields of the message. Vectors and the image travel as little-endian binary
(float64 ``<f8``, uint8 image plus ``image_shape = [H, W]``), decoded with ``np.frombuffer`` (no
copy).
`decode` raises only `ProtocolError`, whatever the bytes.
"""

from __future__ import annotations

import msgpack
import numpy as np

from protocol.errors import ProtocolError
from protocol.ids import check_swarm_id
from protocol.limits import (
    BELIEF_FLOATS,
    MAX_CLASSES,
    MAX_COUNTERS,
    MAX_MESSAGE_BYTES,
    MAX_ROBOTS,
    MAX_SNAPSHOT_PARTICLES,
    MAX_TEXT_CHARS,
    Limits,
)
from protocol.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    GraphUpdate,
    LinkCommand,
    LinkReply,
    SensorFrame,
    WorldControl,
    _Message,
)

# Wire types: "int" | "float" | "str" | "bool" | "bin" | "bin?" (bin or nil) | "int?" (int or nil) |
# ("list", T) | ("map", V) (str keys)
# | dict (record with exactly these fields).
_IDS = ("list", "int")
_PAIRS = ("list", ("list", "int"))
_ENTRY = {"owner": "int", "hops": "int", "yaw_rad": "float", "probs": "bin", "belief": "bin?"}
_SPECS: dict[str, dict] = {
    SensorFrame.KIND: {
        "swarm_id": "str",
        "step": "int",
        "time_s": "float",
        "robot_id": "int",
        "image": "bin",
        "image_shape": _IDS,
        "odometry_v_mps": "float",
        "odometry_eta_radps": "float",
        "yaw_rad": "float",
        "neighbours": _IDS,
    },
    GossipWire.KIND: {
        "swarm_id": "str",
        "step": "int",
        "round": "int",
        "sender": "int",
        "done": "bool",
        "entries": ("list", _ENTRY),
    },
    GraphUpdate.KIND: {
        "swarm_id": "str",
        "step": "int",
        "n_robots": "int",
        "edges": _PAIRS,
        "alive": _IDS,
    },
    EstimateMsg.KIND: {
        "swarm_id": "str",
        "step": "int",
        "robot_id": "int",
        "pose": "bin",
        "covariance": "bin",
        "fused_probs": "bin",
        "fused_owners": _IDS,
        "counters": ("map", "int"),
        "own_probs": "bin",
        "particles": "bin?",
        "status": "str",
    },
    WorldControl.KIND: {"swarm_id": "str", "step": "int", "action": "str", "reason": "str"},
    LinkCommand.KIND: {
        "swarm_id": "str",
        "action": "str",
        "pairs": _PAIRS,
        "groups": _PAIRS,
        "at_step": "int?",
    },
    LinkReply.KIND: {
        "swarm_id": "str",
        "ok": "bool",
        "message": "str",
        "edges": _PAIRS,
        "components": _PAIRS,
        "cut_pairs": _PAIRS,
        "partition_groups": _PAIRS,
        "applies_from_step": "int",
    },
}
_SCALARS = {
    "int": (int,),
    "float": (float,),
    "str": (str,),
    "bool": (bool,),
    "bin": (bytes,),
    "bin?": (bytes, type(None)),
    "int?": (int, type(None)),
}
_HEADER = ("schema", "kind")
INTERNAL_ERROR = "decoder bug:"  # marks the guard's message; tests assert it never appears


# ----------------------------------------------------------------------------------------- encode
def encode(msg: _Message) -> bytes:
    """The msgpack bytes of a message (ProtocolError 'too_large' if over MAX_MESSAGE_BYTES)."""
    kind = getattr(type(msg), "KIND", None)
    if MESSAGE_TYPES.get(kind) is not type(msg):
        raise TypeError(f"encode() takes a protocol message, got {type(msg).__name__}")
    wire = {"schema": SCHEMA_VERSION, "kind": kind, **_TO_WIRE[kind](msg)}
    data = msgpack.packb(wire, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            "too_large", f"{kind} encodes to {len(data)} bytes, more than {MAX_MESSAGE_BYTES}"
        )
    return data


def _f8(array: np.ndarray) -> bytes:
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _lists(items: tuple) -> list[list[int]]:
    return [list(item) for item in items]


_TO_WIRE = {
    SensorFrame.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "step": m.step,
        "time_s": m.time_s,
        "robot_id": m.robot_id,
        "image": np.ascontiguousarray(m.image).tobytes(),
        "image_shape": list(m.image.shape[:2]),
        "odometry_v_mps": m.odometry_v_mps,
        "odometry_eta_radps": m.odometry_eta_radps,
        "yaw_rad": m.yaw_rad,
        "neighbours": list(m.neighbours),
    },
    GossipWire.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "step": m.step,
        "round": m.round,
        "sender": m.sender,
        "done": m.done,
        "entries": [
            {
                "owner": e.owner,
                "hops": e.hops,
                "yaw_rad": e.yaw_rad,
                "probs": _f8(e.probs),
                "belief": None if e.belief is None else _f8(e.belief),
            }
            for e in m.entries
        ],
    },
    GraphUpdate.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "step": m.step,
        "n_robots": m.n_robots,
        "edges": _lists(m.edges),
        "alive": list(m.alive),
    },
    EstimateMsg.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "step": m.step,
        "robot_id": m.robot_id,
        "pose": _f8(m.pose),
        "covariance": _f8(m.covariance),
        "fused_probs": _f8(m.fused_probs),
        "fused_owners": list(m.fused_owners),
        "counters": dict(m.counters),
        "own_probs": _f8(m.own_probs),
        "particles": None if m.particles is None else _f8(m.particles),
        "status": m.status,
    },
    WorldControl.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "step": m.step,
        "action": m.action,
        "reason": m.reason,
    },
    LinkCommand.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "action": m.action,
        "pairs": _lists(m.pairs),
        "groups": _lists(m.groups),
        "at_step": m.at_step,
    },
    LinkReply.KIND: lambda m: {
        "swarm_id": m.swarm_id,
        "ok": m.ok,
        "message": m.message,
        "edges": _lists(m.edges),
        "components": _lists(m.components),
        "cut_pairs": _lists(m.cut_pairs),
        "partition_groups": _lists(m.partition_groups),
        "applies_from_step": m.applies_from_step,
    },
}


# ----------------------------------------------------------------------------------------- decode
def decode(kind_or_class: str | type, data: object, limits: Limits | None = None) -> _Message:
    """Parse and validate `data` as a message of `kind_or_class` (a KIND string or a message class).

    Raises ProtocolError (see protocol.errors.REASONS) and nothing else for any `data`.
    """
    kind = kind_or_class if isinstance(kind_or_class, str) else getattr(kind_or_class, "KIND", None)
    if kind not in MESSAGE_TYPES:
        raise ValueError(
            f"unknown message kind {kind_or_class!r}; choose one of {sorted(MESSAGE_TYPES)}"
        )
    limits = Limits() if limits is None else limits
    if not isinstance(limits, Limits):
        raise TypeError(f"limits must be a protocol.Limits, got {type(limits).__name__}")
    try:
        wire = _unpack(data, limits)
        fields = _check_header_and_types(kind, wire)
        if limits.swarm_id is not None and fields["swarm_id"] != limits.swarm_id:
            raise ProtocolError(
                "wrong_swarm",
                f"{kind} of swarm {fields['swarm_id']!r}, expected {limits.swarm_id!r}",
            )
        check_swarm_id(fields["swarm_id"])
        msg = _FROM_WIRE[kind](fields, limits)
        msg.check_limits(limits)
        return msg
    except ProtocolError:
        raise
    except (
        Exception
    ) as error:  # guard: no other exception type may leave decode (tests assert it never fires)
        raise ProtocolError(
            "malformed", f"{kind}: {INTERNAL_ERROR} {type(error).__name__}: {error}"
        ) from None


def _reject_ext(code: int, data: bytes) -> None:
    raise ProtocolError("malformed", f"msgpack extension type {code} is not allowed")


def _unpack(data: object, limits: Limits) -> object:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError("malformed", f"payload must be bytes, got {type(data).__name__}")
    size = memoryview(data).nbytes
    if size > limits.max_message_bytes:
        raise ProtocolError(
            "too_large", f"payload of {size} bytes, more than {limits.max_message_bytes}"
        )
    try:
        return msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            ext_hook=_reject_ext,
            max_str_len=4 * MAX_TEXT_CHARS,
            max_bin_len=limits.max_message_bytes,
            max_array_len=MAX_ROBOTS * (MAX_ROBOTS - 1) // 2,
            max_map_len=MAX_COUNTERS + 16,
            max_ext_len=0,
        )
    except ProtocolError:
        raise
    except Exception as error:  # msgpack raises ValueError, ExtraData, FormatError, StackError, ...
        raise ProtocolError(
            "malformed", f"not a msgpack message: {type(error).__name__}: {error}"
        ) from None


def _check_header_and_types(kind: str, wire: object) -> dict:
    if type(wire) is not dict:
        raise ProtocolError("malformed", f"message must be a map, got {type(wire).__name__}")
    schema = wire.get("schema")
    if type(schema) is not int:
        raise ProtocolError("malformed", "missing or non-int 'schema' field")
    if schema != SCHEMA_VERSION:
        raise ProtocolError(
            "schema_version", f"schema {schema}, this build speaks {SCHEMA_VERSION}"
        )
    if wire.get("kind") != kind:
        found = wire.get("kind")
        reason = "wrong_kind" if type(found) is str and found in MESSAGE_TYPES else "malformed"
        raise ProtocolError(reason, f"expected a {kind!r} message, got kind {found!r}")
    fields = {key: value for key, value in wire.items() if key not in _HEADER}
    _check_type(kind, fields, _SPECS[kind])
    return fields


def _check_type(path: str, value: object, spec: object) -> None:
    """Exact wire types (bool is not int, int is not float); recursion depth bounded by the spec."""
    if isinstance(spec, str):
        if type(value) not in _SCALARS[spec]:
            raise ProtocolError("malformed", f"{path} must be {spec}, got {type(value).__name__}")
    elif isinstance(spec, dict):
        if type(value) is not dict:
            raise ProtocolError("malformed", f"{path} must be a map, got {type(value).__name__}")
        if set(value) != set(spec):
            missing, extra = (
                sorted(set(spec) - set(value)),
                sorted(map(str, set(value) - set(spec))),
            )
            raise ProtocolError(
                "malformed", f"{path}: missing fields {missing}, unknown fields {extra}"
            )
        for name, field_spec in spec.items():
            _check_type(f"{path}.{name}", value[name], field_spec)
    elif spec[0] == "list":
        if type(value) is not list:
            raise ProtocolError("malformed", f"{path} must be a list, got {type(value).__name__}")
        for index, item in enumerate(value):
            _check_type(f"{path}[{index}]", item, spec[1])
    else:  # ("map", value_spec) with str keys
        if type(value) is not dict:
            raise ProtocolError("malformed", f"{path} must be a map, got {type(value).__name__}")
        for key, item in value.items():
            _check_type(f"{path} key", key, "str")
            _check_type(f"{path}[{key!r}]", item, spec[1])


def _floats(name: str, data: bytes, max_count: int, exact: bool = False) -> np.ndarray:
    """float64 values read in place from `data`: at most `max_count`, or exactly that many."""
    if exact and len(data) != 8 * max_count:
        raise ProtocolError(
            "bad_value", f"{name} has {len(data)} bytes, expected {max_count} float64"
        )
    if len(data) % 8 != 0:
        raise ProtocolError(
            "bad_value", f"{name}: {len(data)} bytes is not a whole number of float64"
        )
    if len(data) // 8 > max_count:
        raise ProtocolError("too_large", f"{name}: {len(data) // 8} values, more than {max_count}")
    return np.frombuffer(data, dtype="<f8")


def _image(fields: dict, limits: Limits) -> np.ndarray:
    shape = fields["image_shape"]
    if len(shape) != 2:
        raise ProtocolError("bad_value", f"image_shape must be [H, W], got {len(shape)} values")
    height_px, width_px = shape
    if not (height_px >= 1 and width_px >= 1):
        raise ProtocolError("bad_value", f"image_shape {shape} must be positive")
    if max(height_px, width_px) > limits.max_image_side_px:
        raise ProtocolError(
            "too_large", f"image {height_px}x{width_px} over {limits.max_image_side_px} px per side"
        )
    data = fields["image"]
    if len(data) != height_px * width_px * 3:
        raise ProtocolError(
            "bad_value", f"image has {len(data)} bytes, H*W*3 = {height_px * width_px * 3}"
        )
    return np.frombuffer(data, dtype=np.uint8).reshape(height_px, width_px, 3)


def _frame(f: dict, limits: Limits) -> SensorFrame:
    return SensorFrame(
        swarm_id=f["swarm_id"],
        step=f["step"],
        time_s=f["time_s"],
        robot_id=f["robot_id"],
        image=_image(f, limits),
        odometry_v_mps=f["odometry_v_mps"],
        odometry_eta_radps=f["odometry_eta_radps"],
        yaw_rad=f["yaw_rad"],
        neighbours=f["neighbours"],
    )


def _gossip(f: dict, limits: Limits) -> GossipWire:
    if len(f["entries"]) > limits.max_entries:
        raise ProtocolError(
            "too_large", f"{len(f['entries'])} entries, more than {limits.max_entries}"
        )
    entries = tuple(
        GossipEntryWire(
            owner=e["owner"],
            hops=e["hops"],
            yaw_rad=e["yaw_rad"],
            probs=_floats("probs", e["probs"], MAX_CLASSES),
            belief=_belief(e["belief"]),
        )
        for e in f["entries"]
    )
    return GossipWire(
        swarm_id=f["swarm_id"],
        step=f["step"],
        round=f["round"],
        sender=f["sender"],
        done=f["done"],
        entries=entries,
    )


def _estimate(f: dict, limits: Limits) -> EstimateMsg:
    return EstimateMsg(
        swarm_id=f["swarm_id"],
        step=f["step"],
        robot_id=f["robot_id"],
        pose=_floats("pose", f["pose"], 3, exact=True),
        covariance=_floats("covariance", f["covariance"], 9, exact=True).reshape(3, 3),
        fused_probs=_floats("fused_probs", f["fused_probs"], MAX_CLASSES),
        fused_owners=f["fused_owners"],
        counters=f["counters"],
        own_probs=_floats("own_probs", f["own_probs"], MAX_CLASSES),
        particles=None if f["particles"] is None else _particles(f["particles"]),
        status=f["status"],
    )


def _belief(data: bytes | None) -> np.ndarray | None:
    if data is None:
        return None
    if len(data) != 8 * BELIEF_FLOATS:
        raise ProtocolError(
            "bad_belief", f"belief has {len(data)} bytes, expected {BELIEF_FLOATS} float64"
        )
    return np.frombuffer(data, dtype="<f8")


def _particles(data: bytes) -> np.ndarray:
    if len(data) % 24 != 0:
        raise ProtocolError(
            "bad_value", f"particles: {len(data)} bytes is not a whole number of (x, y, yaw) rows"
        )
    return _floats("particles", data, 3 * MAX_SNAPSHOT_PARTICLES).reshape(-1, 3)


_FROM_WIRE = {
    SensorFrame.KIND: _frame,
    GossipWire.KIND: _gossip,
    GraphUpdate.KIND: lambda f, limits: GraphUpdate(**f),
    EstimateMsg.KIND: _estimate,
    WorldControl.KIND: lambda f, limits: WorldControl(**f),
    LinkCommand.KIND: lambda f, limits: LinkCommand(**f),
    LinkReply.KIND: lambda f, limits: LinkReply(**f),
}

__all__ = ["decode", "encode"]
