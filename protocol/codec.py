"""msgpack codec: ``encode(msg) -> bytes`` and ``decode(kind, data, limits) -> msg``.

Wire form: one msgpack map ``{"schema": SCHEMA_VERSION, "kind": <KIND>, <field>: <value>, ...}``
with exactly the fields of the message, in declaration order. What each field is on the wire (its
msgpack type, binary little-endian float64 vectors and uint8 image plus ``image_shape = [H, W]``,
decoded with ``np.frombuffer``: no copy) comes from its declaration (protocol/messages.py,
protocol/fields.py); nothing here is per message kind.
`decode` raises only `ProtocolError`, whatever the bytes.
"""

from __future__ import annotations

from collections.abc import Callable

import msgpack

from protocol.errors import ProtocolError
from protocol.fields import Records
from protocol.ids import check_swarm_id
from protocol.limits import (
    MAX_COUNTERS,
    MAX_MESSAGE_BYTES,
    MAX_ROBOTS,
    MAX_TEXT_CHARS,
    Limits,
)
from protocol.messages import MESSAGE_TYPES, SCHEMA_VERSION, _Message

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
# kind -> (field, key) of each of its Records fields: what decode's `skip` may leave out
_RECORD_KEYS = {
    kind: tuple((name, field.key) for name, field in cls.FIELDS if isinstance(field, Records))
    for kind, cls in MESSAGE_TYPES.items()
}
INTERNAL_ERROR = "decoder bug:"  # marks the guard's message; tests assert it never appears


# ----------------------------------------------------------------------------------------- encode
def encode(msg: _Message) -> bytes:
    """The msgpack bytes of a message (ProtocolError 'too_large' if over MAX_MESSAGE_BYTES)."""
    kind = getattr(type(msg), "KIND", None)
    if MESSAGE_TYPES.get(kind) is not type(msg):
        raise TypeError(f"encode() takes a protocol message, got {type(msg).__name__}")
    data = msgpack.packb(msg.to_wire({"schema": SCHEMA_VERSION, "kind": kind}), use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(
            "too_large", f"{kind} encodes to {len(data)} bytes, more than {MAX_MESSAGE_BYTES}"
        )
    return data


# ----------------------------------------------------------------------------------------- decode
def decode(
    kind_or_class: str | type,
    data: object,
    limits: Limits | None = None,
    *,
    skip: Callable[[int], bool] | None = None,
) -> _Message:
    """Parse and validate `data` as a message of `kind_or_class` (a KIND string or a message class).

    `skip(key)` true for the key of a record (fields.Records, e.g. a gossip entry's owner): that
    record is left out before any check, neither validated nor converted; for a receiver that
    ignores such records anyway (an agent, entries it knows: GossipState.knows). Only records whose
    key is an int are looked at, and only in a list of at most `limits.max_entries`; every record
    kept, and the rest of the message, is checked as always.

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
        if skip is not None:
            wire = _without_skipped_records(kind, wire, skip, limits)
        fields = _check_header_and_types(kind, wire)
        if limits.swarm_id is not None and fields["swarm_id"] != limits.swarm_id:
            raise ProtocolError(
                "wrong_swarm",
                f"{kind} of swarm {fields['swarm_id']!r}, expected {limits.swarm_id!r}",
            )
        check_swarm_id(fields["swarm_id"])
        msg = MESSAGE_TYPES[kind].from_wire(fields, limits)
        msg.check_limits(limits)
        return msg
    except ProtocolError:
        raise
    # guard: no other exception type may leave decode (tests assert it never fires)
    except Exception as error:
        raise ProtocolError(
            "malformed", f"{kind}: {INTERNAL_ERROR} {type(error).__name__}: {error}"
        ) from None


def _without_skipped_records(
    kind: str, wire: object, skip: Callable[[int], bool], limits: Limits
) -> object:
    """`wire` with the records whose key `skip` names left out (decode's `skip`); anything
    malformed is left in, for the checks to reject."""
    if type(wire) is not dict or not _RECORD_KEYS[kind]:
        return wire
    kept = dict(wire)
    for name, key in _RECORD_KEYS[kind]:
        records = wire.get(name)
        if type(records) is list and len(records) <= limits.max_entries:
            kept[name] = [
                record
                for record in records
                if not (type(record) is dict and type(record.get(key)) is int and skip(record[key]))
            ]
    return kept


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
    _check_type(kind, fields, MESSAGE_TYPES[kind].WIRE_TYPES)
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
            item = value[name]
            # a scalar field inline: its path is only written out for the error
            if type(field_spec) is not str or type(item) not in _SCALARS[field_spec]:
                _check_type(f"{path}.{name}", item, field_spec)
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


__all__ = ["decode", "encode"]
