"""Fuzzing the decoders: whatever the bytes, decode returns a valid message or raises ProtocolError.

About 6,000 cases in total; the file runs in well under 30 s. The nightly-sized test (marker
``nightly``, deselected by default) runs >= 10,000 cases per decoder: ``python -m pytest -m nightly
--timeout 0 tests/test_protocol_fuzz.py``.
"""

from __future__ import annotations

import math

import msgpack  # tests craft raw wire data
import numpy as np
import protocol_samples as samples
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import (
    MESSAGE_TYPES,
    REASONS,
    GossipEntryWire,
    GossipWire,
    Limits,
    ProtocolError,
    decode,
    encode,
)
from protocol.codec import INTERNAL_ERROR

KINDS = sorted(MESSAGE_TYPES)
LIMITS = Limits(swarm_id=samples.SWARM, n_robots=samples.N_ROBOTS, n_classes=samples.N_CLASSES)
FUZZ = settings(
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def decode_or_reject(kind: str, data, limits: Limits = LIMITS):
    """The decoded message, or None after checking the rejection is a clean ProtocolError."""
    try:
        msg = decode(kind, data, limits)
    except ProtocolError as error:
        assert error.reason in REASONS
        # the decode guard must never fire
        assert INTERNAL_ERROR not in error.message, error.message
        return None
    assert type(msg) is MESSAGE_TYPES[kind]
    again = encode(msg)
    assert decode(kind, again, limits) == msg
    assert encode(decode(kind, again, limits)) == again  # stable
    return msg


# msgpack-representable garbage, nested a few levels
_ints = st.one_of(
    st.integers(-5, 300),
    st.integers(-(2**63), 2**64 - 1),
    st.sampled_from([2**31, 2**31 - 1, 2**16]),
)
_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -0.0, 1e308]),
)
_leaves = st.one_of(
    st.none(),
    st.booleans(),
    _ints,
    _floats,
    st.text(max_size=20),
    st.binary(max_size=80),
    st.sampled_from(["test-swarm", "frame", "gossip", "cut", "partition", "stop"]),
)
garbage = st.recursive(
    _leaves,
    lambda children: st.one_of(
        st.lists(children, max_size=6), st.dictionaries(st.text(max_size=12), children, max_size=6)
    ),
    max_leaves=8,
)


@settings(FUZZ, max_examples=1200)
@given(kind=st.sampled_from(KINDS), data=st.binary(max_size=600))
def test_random_bytes_are_rejected_cleanly(kind, data):
    decode_or_reject(kind, data)


@pytest.mark.slow
@settings(FUZZ, max_examples=1000)
@given(kind=st.sampled_from(KINDS), obj=garbage)
def test_random_msgpack_objects_are_rejected_cleanly(kind, obj):
    decode_or_reject(kind, msgpack.packb(obj, use_bin_type=True))


@pytest.mark.slow
@settings(FUZZ, max_examples=800)
@given(kind=st.sampled_from(KINDS), data=st.data())
def test_header_valid_maps_with_garbage_fields(kind, data):
    """Right schema, kind and field names; random values: exercises every field validator."""
    wire = msgpack.unpackb(encode(samples.BUILDERS[kind]()), raw=False)
    names = [name for name in wire if name not in ("schema", "kind")]
    for name in data.draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True)):
        wire[name] = data.draw(garbage)
    decode_or_reject(kind, msgpack.packb(wire, use_bin_type=True))


def _paths(node, prefix=()):
    """Every path into a wire value (map keys and list indices)."""
    yield prefix
    if isinstance(node, dict):
        for key, child in node.items():
            yield from _paths(child, (*prefix, key))
    elif isinstance(node, list):
        for index, child in enumerate(node):
            yield from _paths(child, (*prefix, index))


nasty = st.one_of(
    st.sampled_from(
        [
            math.nan,
            math.inf,
            -math.inf,
            -1,
            -1.0,
            0,
            2**31,
            2**63,
            2**64 - 1,
            True,
            False,
            None,
            "",
            [],
            {},
        ]
    ),
    st.binary(min_size=0, max_size=64),
    st.builds(lambda n: np.full(n, 1.0 / max(n, 1)).tobytes(), st.integers(0, 70)),
    st.builds(lambda n: b"\x00" * n, st.sampled_from([7, 24, 71, 72, 73, 60, 600])),
    st.lists(st.integers(-2, 300), max_size=8),
    st.lists(st.lists(st.integers(-1, 5), max_size=4), max_size=4),
    st.lists(st.lists(st.lists(st.none(), max_size=2), max_size=2), max_size=2),  # nested garbage
    garbage,
)


@pytest.mark.slow
@settings(FUZZ, max_examples=1500)
@given(kind=st.sampled_from(KINDS), data=st.data())
def test_valid_messages_with_a_mutated_field(kind, data):
    wire = msgpack.unpackb(encode(samples.BUILDERS[kind]()), raw=False)
    paths = [path for path in _paths(wire) if path]
    path = data.draw(st.sampled_from(paths))
    node = wire
    for key in path[:-1]:
        node = node[key]
    if data.draw(st.booleans()) and isinstance(node, dict):
        del node[path[-1]]
    else:
        node[path[-1]] = data.draw(nasty)
    decode_or_reject(kind, msgpack.packb(wire, use_bin_type=True))


@settings(FUZZ, max_examples=800)
@given(kind=st.sampled_from(KINDS), data=st.data())
def test_byte_level_mutations_of_valid_encodings(kind, data):
    encoded = bytearray(encode(samples.BUILDERS[kind]()))
    for _ in range(data.draw(st.integers(1, 4))):
        if not encoded:
            break
        position = data.draw(st.integers(0, len(encoded) - 1))
        action = data.draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        if action == "flip":
            encoded[position] = data.draw(st.integers(0, 255))
        elif action == "insert":
            encoded[position:position] = data.draw(st.binary(min_size=1, max_size=8))
        elif action == "delete" and len(encoded) > 1:
            del encoded[position]
        elif action == "truncate":
            encoded = encoded[:position]
    decode_or_reject(kind, bytes(encoded))


@st.composite
def gossip_messages(draw):
    n_classes = draw(st.integers(1, 8))
    owners = draw(
        st.lists(st.integers(0, samples.N_ROBOTS - 1), unique=True, max_size=samples.N_ROBOTS)
    )
    entries = []
    for owner in owners:
        weights = np.array(
            draw(st.lists(st.floats(0.0, 1e6), min_size=n_classes, max_size=n_classes))
        )
        probs = (
            np.full(n_classes, 1.0 / n_classes) if weights.sum() == 0 else weights / weights.sum()
        )
        entries.append(
            GossipEntryWire(
                owner=owner,
                hops=draw(st.integers(0, samples.N_ROBOTS)),
                yaw_rad=draw(st.floats(-math.pi, math.pi)),
                probs=probs,
            )
        )
    return GossipWire(
        swarm_id=draw(st.from_regex(r"[a-z0-9_-]{1,32}", fullmatch=True)),
        step=draw(st.integers(0, 2**31 - 1)),
        round=draw(st.integers(0, 2**16 - 1)),
        sender=draw(st.integers(0, samples.N_ROBOTS - 1)),
        done=draw(st.booleans()),
        entries=tuple(entries),
    )


@settings(FUZZ, max_examples=500)
@given(msg=gossip_messages())
def test_random_valid_gossip_round_trips_stably(msg):
    data = encode(msg)
    decoded = decode(GossipWire, data, Limits(swarm_id=msg.swarm_id, n_robots=samples.N_ROBOTS))
    assert decoded == msg
    assert encode(decoded) == data


@pytest.mark.parametrize("kind", KINDS)
def test_every_truncation_of_every_kind_is_rejected(kind):
    encoded = encode(samples.BUILDERS[kind]())
    for end in range(len(encoded)):
        assert decode_or_reject(kind, encoded[:end]) is None


_belief_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, 1.0 + 1e-12, 1e6, 1e7 + 1, -1e-300]),
)


@settings(max_examples=400, deadline=None)
@given(values=st.lists(_belief_floats, min_size=7, max_size=7))
def test_fuzzed_belief_summaries_are_valid_or_rejected_as_bad_belief(values):
    """Any 7 float64 as a belief: decoded only if finite, bounded, symmetric PSD covariance,
    confidence in [0, 1]."""
    wire = msgpack.unpackb(encode(samples.gossip()), raw=False)
    wire["entries"][1]["belief"] = np.asarray(values, dtype="<f8").tobytes()
    try:
        msg = decode("gossip", msgpack.packb(wire, use_bin_type=True))
    except ProtocolError as error:
        assert error.reason == "bad_belief"
        return
    x, y, cxx, cxy, cyx, cyy, confidence = msg.entries[1].belief
    assert np.all(np.isfinite(msg.entries[1].belief)) and cxy == cyx and cxx >= 0 and cyy >= 0
    assert 0.0 <= confidence <= 1.0 and max(abs(x), abs(y)) <= 1e7 and max(cxx, cyy) <= 1e6


# ---- nightly size: >= 10,000 cases per decoder (pytest -m nightly tests/test_protocol_fuzz.py) ---
NIGHTLY_EXAMPLES = 10_000


@st.composite
def _hostile_encodings(draw, kind: str) -> bytes:
    """One of the attacks above, for one kind: random bytes, msgpack garbage, a valid message with
    garbage fields, a mutated field or a deleted one, or byte-level mutations of a valid
    encoding."""
    valid = encode(samples.BUILDERS[kind]())
    attack = draw(st.sampled_from(["bytes", "garbage", "fields", "mutate", "bytes_mutate"]))
    if attack == "bytes":
        return draw(st.binary(max_size=600))
    if attack == "garbage":
        return msgpack.packb(draw(garbage), use_bin_type=True)
    wire = msgpack.unpackb(valid, raw=False)
    if attack == "fields":
        names = [name for name in wire if name not in ("schema", "kind")]
        for name in draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True)):
            wire[name] = draw(garbage)
        return msgpack.packb(wire, use_bin_type=True)
    if attack == "mutate":
        path = draw(st.sampled_from([p for p in _paths(wire) if p]))
        node = wire
        for key in path[:-1]:
            node = node[key]
        if draw(st.booleans()) and isinstance(node, dict):
            del node[path[-1]]
        else:
            node[path[-1]] = draw(nasty)
        return msgpack.packb(wire, use_bin_type=True)
    encoded = bytearray(valid)
    for _ in range(draw(st.integers(1, 4))):
        if not encoded:
            break
        position = draw(st.integers(0, len(encoded) - 1))
        encoded[position] = draw(st.integers(0, 255))
    return bytes(encoded)


@pytest.mark.nightly
@pytest.mark.parametrize("kind", KINDS)
def test_nightly_ten_thousand_hostile_inputs_per_decoder(kind):
    seen = [0]

    @settings(FUZZ, max_examples=NIGHTLY_EXAMPLES)
    @given(data=_hostile_encodings(kind))
    def run(data):
        seen[0] += 1
        decode_or_reject(kind, data)

    run()
    assert seen[0] >= NIGHTLY_EXAMPLES, f"hypothesis ran only {seen[0]} cases for {kind}"
