"""protocol: round trips of every message, every validation rule with its reason, key layout."""

from __future__ import annotations

import copy
import math
import pickle
import re
from pathlib import Path

import msgpack  # tests craft raw wire data; production code leaves msgpack to protocol/
import numpy as np
import protocol_samples as samples
import pytest

import protocol
from protocol import (
    MESSAGE_TYPES,
    REASONS,
    SCHEMA_VERSION,
    GossipWire,
    Limits,
    LinkCommand,
    ProtocolError,
    SwarmKeys,
    attachment_step,
    decode,
    encode,
    step_attachment,
)
from protocol.codec import INTERNAL_ERROR

LIMITS = Limits(swarm_id=samples.SWARM, n_robots=samples.N_ROBOTS, n_classes=samples.N_CLASSES)
DELETE = object()


def wire_of(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def mutated(msg, path: tuple, value) -> bytes:
    """encode(msg) with the wire value at `path` replaced by `value` (or deleted)."""
    wire = wire_of(msg)
    node = wire
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgpack.packb(wire, use_bin_type=True)


def reason_of(kind: str, data, limits: Limits = LIMITS) -> str:
    with pytest.raises(ProtocolError) as caught:
        decode(kind, data, limits)
    assert caught.value.reason in REASONS
    assert INTERNAL_ERROR not in caught.value.message, caught.value.message
    return caught.value.reason


# ------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("kind", sorted(samples.BUILDERS))
def test_round_trip_every_kind(kind):
    msg = samples.BUILDERS[kind]()
    data = encode(msg)
    decoded = decode(kind, data, LIMITS)
    assert type(decoded) is type(msg)
    assert decoded == msg
    assert encode(decoded) == data  # stable
    assert decode(MESSAGE_TYPES[kind], data) == msg  # class form, default limits


def test_wire_carries_schema_kind_and_exact_fields():
    wire = wire_of(samples.gossip())
    assert wire["schema"] == SCHEMA_VERSION and wire["kind"] == "gossip"
    assert set(wire) == {"schema", "kind", "swarm_id", "step", "round", "sender", "done", "entries"}
    assert set(wire["entries"][0]) == {"owner", "hops", "yaw_rad", "probs", "belief"}
    assert wire["entries"][0]["probs"] == np.array([0.2, 0.3, 0.5], dtype="<f8").tobytes()
    assert wire["entries"][0]["belief"] is None
    assert wire["entries"][1]["belief"] == samples.BELIEF.astype("<f8").tobytes()


def test_decoded_frame_fields_and_arrays_are_read_only_views():
    msg = decode("frame", encode(samples.frame()), LIMITS)
    assert (msg.swarm_id, msg.step, msg.time_s, msg.robot_id) == (samples.SWARM, 12, 6.0, 1)
    assert (msg.odometry_v_mps, msg.odometry_eta_radps, msg.yaw_rad, msg.neighbours) == (
        0.8,
        -0.1,
        1.25,
        (0, 3),
    )
    assert msg.image.dtype == np.uint8 and msg.image.shape == (4, 5, 3)
    assert np.array_equal(msg.image, samples.image())
    # a view on the payload bytes
    assert not msg.image.flags.writeable and not msg.image.flags.owndata
    with pytest.raises(ValueError):
        msg.image[0, 0, 0] = 1


def test_decoded_estimate_fields():
    msg = decode("estimate", encode(samples.estimate()), LIMITS)
    assert msg.pose.dtype == np.float64 and msg.pose.tolist() == [10.0, -4.5, 3.0]
    assert msg.covariance.shape == (3, 3) and msg.covariance[1, 2] == 0.01
    assert msg.fused_probs.tolist() == [0.1, 0.6, 0.3]
    assert msg.fused_owners == (0, 1, 3)
    assert dict(msg.counters) == {"drop_malformed": 0, "drop_wrong_swarm": 2, "gossip_rounds": 3}
    with pytest.raises(TypeError):
        msg.counters["gossip_rounds"] = 4  # read-only mapping
    assert msg.own_probs.tolist() == [0.0, 0.9, 0.1]
    assert msg.particles.shape == (2, 3) and msg.particles[1].tolist() == [11.0, -5.0, -2.5]
    assert msg.status == "lost"
    without = samples.estimate(particles=None, fused_owners=())
    assert decode("estimate", encode(without), LIMITS) == without
    assert wire_of(without)["particles"] is None


def test_decoded_gossip_entries():
    msg = decode(GossipWire, encode(samples.gossip()), LIMITS)
    assert [(e.owner, e.hops, e.yaw_rad) for e in msg.entries] == [(1, 0, 0.5), (3, 2, -3.0)]
    assert msg.entries[1].probs.tolist() == [1.0, 0.0, 0.0]
    assert msg.done is False and msg.round == 2 and msg.sender == 1


def test_skipped_entries_are_left_out_unchecked_and_the_rest_checked_as_always():
    msg = samples.gossip()  # entries of owners 1 and 3
    data = encode(msg)
    asked = []
    kept = decode(GossipWire, data, LIMITS, skip=lambda owner: asked.append(owner) or owner == 3)
    assert asked == [1, 3]
    assert kept == samples.gossip(entries=msg.entries[:1])
    assert decode(GossipWire, data, LIMITS, skip=lambda owner: True).entries == ()
    # a broken entry of a skipped owner is never looked at; of a kept owner it is rejected
    broken = mutated(msg, ("entries", 1, "probs"), b"\x00\x01")
    assert decode(GossipWire, broken, LIMITS, skip=lambda owner: owner == 3).entries[0].owner == 1
    with pytest.raises(ProtocolError) as caught:
        decode(GossipWire, broken, LIMITS, skip=lambda owner: owner == 1)
    assert caught.value.reason == "bad_value"
    # a record whose key is no int (a bool, a string) is kept, for the checks to reject
    for owner in (True, "3"):
        with pytest.raises(ProtocolError) as caught:
            decode(
                GossipWire,
                mutated(msg, ("entries", 1, "owner"), owner),
                LIMITS,
                skip=lambda owner: True,
            )
        assert caught.value.reason == "malformed"
    # more records than Limits.max_entries: rejected as without `skip`
    few = Limits(swarm_id=samples.SWARM, max_entries=1)
    for skip in (None, lambda owner: owner == 3):
        with pytest.raises(ProtocolError) as caught:
            decode(GossipWire, data, few, skip=skip)
        assert caught.value.reason == "too_large"
    # a message without records: `skip` changes nothing
    command = LinkCommand(samples.SWARM, "cut", pairs=((0, 1),))
    assert decode(LinkCommand, encode(command), skip=lambda owner: True) == command


def test_empty_gossip_and_defaults_round_trip():
    for msg in (
        samples.gossip(entries=(), done=True),
        LinkCommand(samples.SWARM, "list"),
        protocol.LinkReply(samples.SWARM, ok=False, message="no such robot 9"),
    ):
        assert decode(type(msg), encode(msg)) == msg


def test_constructors_normalise_sets_and_accept_numpy_scalars():
    cmd = samples.link_command(pairs=[(np.int64(3), 1), [2, 0]])
    assert cmd.pairs == ((0, 2), (1, 3))
    partition = LinkCommand(samples.SWARM, "partition", groups=[[3, 1], [2], [0]])
    assert partition.groups == ((0,), (1, 3), (2,))
    assert samples.frame(neighbours=[3, np.int32(0)], robot_id=np.int64(1)).neighbours == (0, 3)
    assert samples.graph(edges=[(1, 3), (0, 1)]).edges == ((0, 1), (1, 3))


def test_constructor_copies_writeable_arrays():
    probs = np.array([0.5, 0.5])
    entry = samples.entry(probs=probs)
    probs[0] = 9.0
    assert entry.probs.tolist() == [0.5, 0.5]
    assert not entry.probs.flags.writeable
    frame = samples.frame(image=np.zeros((2, 2, 3), np.uint8))
    assert not frame.image.flags.writeable


def test_messages_pickle_and_deepcopy():
    for msg in samples.all_messages():
        assert pickle.loads(pickle.dumps(msg)) == msg
        assert copy.deepcopy(msg) == msg
    assert not pickle.loads(pickle.dumps(samples.estimate())).pose.flags.writeable


def test_equality_compares_array_contents():
    assert samples.estimate() == samples.estimate()
    assert samples.estimate() != samples.estimate(pose=np.array([10.0, -4.5, 2.9]))
    assert samples.frame() != samples.frame(image=samples.image(4, 4))
    assert samples.gossip() != samples.graph()


def test_encode_rejects_non_messages_and_decode_unknown_kinds():
    with pytest.raises(TypeError):
        encode({"kind": "gossip"})
    with pytest.raises(TypeError):
        encode(samples.entry())  # nested only
    with pytest.raises(ValueError, match="unknown message kind"):
        decode("hello", b"")


def test_protocol_error_reason_is_checked():
    error = ProtocolError("too_large", "x")
    assert (
        isinstance(error, ValueError)
        and error.reason == "too_large"
        and str(error) == "too_large: x"
    )
    with pytest.raises(ValueError, match="unknown ProtocolError reason"):
        ProtocolError("oops", "x")


@pytest.mark.parametrize(
    "changes",
    [
        dict(n_robots=0),
        dict(n_robots=1000),
        dict(n_classes=True),
        dict(swarm_id="Bad"),
        dict(max_entries=0),
    ],
)
def test_limits_are_validated(changes):
    with pytest.raises(ValueError, match="Limits"):
        Limits(**changes)


# ------------------------------------------------------------------------- decode-side rejections
ENVELOPE_CASES = [
    (b"", "malformed"),
    (b"\xc1", "malformed"),  # never-used msgpack byte
    (msgpack.packb([1, 2, 3]), "malformed"),  # not a map
    (msgpack.packb({1: 2}), "malformed"),  # int keys (strict_map_key)
    (encode(samples.frame()) + b"\x00", "malformed"),  # trailing bytes
    (msgpack.packb(msgpack.ExtType(5, b"abc")), "malformed"),  # extension types
    (b"\x91" * 5000, "malformed"),  # nesting deeper than any message
    (b"\xdd\xff\xff\xff\xff", "malformed"),  # declares a 4-billion-item array
    (b"\xc6\x7f\xff\xff\xff", "malformed"),  # declares a 2 GiB bin
    (bytes(300_000), "too_large"),  # over max_message_bytes
    ("not bytes", "malformed"),
    (None, "malformed"),
]


@pytest.mark.parametrize("data, reason", ENVELOPE_CASES)
def test_envelope_rejections(data, reason):
    assert reason_of("frame", data) == reason


def test_bytearray_and_memoryview_payloads_are_accepted():
    data = encode(samples.graph())
    assert decode("graph", bytearray(data)) == samples.graph()
    assert decode("graph", memoryview(data)) == samples.graph()


FIELD_CASES = [
    # header
    ("gossip", ("schema",), 1, "schema_version"),
    ("gossip", ("schema",), 3, "schema_version"),
    ("gossip", ("schema",), True, "malformed"),
    ("gossip", ("schema",), "1", "malformed"),
    ("gossip", ("schema",), DELETE, "malformed"),
    ("gossip", ("kind",), "frame", "wrong_kind"),
    ("gossip", ("kind",), "hello", "malformed"),
    ("gossip", ("kind",), DELETE, "malformed"),
    ("gossip", ("extra",), 1, "malformed"),
    ("gossip", ("round",), DELETE, "malformed"),
    # swarm
    ("gossip", ("swarm_id",), "other-swarm", "wrong_swarm"),
    ("gossip", ("swarm_id",), b"test-swarm", "malformed"),
    ("graph", ("swarm_id",), 3, "malformed"),
    # ints: bool is not int, ranges
    ("gossip", ("step",), True, "malformed"),
    ("gossip", ("step",), 1.0, "malformed"),
    ("gossip", ("step",), -1, "bad_value"),
    ("gossip", ("step",), 2**31, "bad_value"),
    ("gossip", ("round",), 2**16, "bad_value"),
    ("gossip", ("sender",), 4, "id_out_of_range"),
    ("gossip", ("sender",), -1, "id_out_of_range"),
    ("gossip", ("sender",), 2**64 - 1, "id_out_of_range"),
    ("gossip", ("done",), 1, "malformed"),
    ("gossip", ("done",), None, "malformed"),
    # gossip entries
    ("gossip", ("entries",), {}, "malformed"),
    ("gossip", ("entries", 0), [1, 0, 0.5, b""], "malformed"),
    ("gossip", ("entries", 0, "extra"), 1, "malformed"),
    ("gossip", ("entries", 0, "owner"), 3, "bad_value"),  # repeated owner
    ("gossip", ("entries", 0, "owner"), 9, "id_out_of_range"),
    ("gossip", ("entries", 0, "hops"), -1, "bad_value"),
    ("gossip", ("entries", 0, "hops"), 5, "bad_value"),  # more than n_robots relays
    ("gossip", ("entries", 0, "yaw_rad"), 4.0, "bad_value"),
    ("gossip", ("entries", 0, "yaw_rad"), math.nan, "bad_value"),
    ("gossip", ("entries", 0, "yaw_rad"), 0, "malformed"),  # int is not float
    (
        "gossip",
        ("entries", 0, "probs"),
        np.array([0.5, 0.5]).tobytes(),
        "bad_value",
    ),  # != n_classes; mixed
    (
        "gossip",
        ("entries", 0, "probs"),
        np.array([0.5, 0.4, 0.0]).tobytes(),
        "bad_value",
    ),  # sum 0.9
    ("gossip", ("entries", 0, "probs"), np.array([1.5, -0.5, 0.0]).tobytes(), "bad_value"),
    ("gossip", ("entries", 0, "probs"), np.array([math.nan, 0.5, 0.5]).tobytes(), "bad_value"),
    ("gossip", ("entries", 0, "probs"), np.array([math.inf, 0.0, 0.0]).tobytes(), "bad_value"),
    ("gossip", ("entries", 0, "probs"), b"\x00" * 23, "bad_value"),
    ("gossip", ("entries", 0, "probs"), b"", "bad_value"),
    ("gossip", ("entries", 0, "probs"), np.full(65, 1 / 65).tobytes(), "too_large"),
    ("gossip", ("entries", 0, "probs"), [0.2, 0.3, 0.5], "malformed"),
    # frame
    ("frame", ("robot_id",), 4, "id_out_of_range"),
    ("frame", ("robot_id",), False, "malformed"),
    ("frame", ("time_s",), 6, "malformed"),
    ("frame", ("time_s",), -0.5, "bad_value"),
    ("frame", ("time_s",), math.inf, "bad_value"),
    ("frame", ("odometry_v_mps",), math.nan, "bad_value"),
    ("frame", ("odometry_eta_radps",), -math.inf, "bad_value"),
    ("frame", ("yaw_rad",), -3.2, "bad_value"),
    ("frame", ("image",), bytes(59), "bad_value"),
    ("frame", ("image",), "pixels", "malformed"),
    ("frame", ("image_shape",), [4, 5, 3], "bad_value"),
    ("frame", ("image_shape",), [0, 5], "bad_value"),
    ("frame", ("image_shape",), [-4, -5], "bad_value"),
    ("frame", ("image_shape",), [300, 300], "too_large"),
    ("frame", ("image_shape",), [2**40, 2**40], "too_large"),
    ("frame", ("image_shape",), [4.0, 5.0], "malformed"),
    ("frame", ("neighbours",), [0, 1], "bad_value"),  # itself
    ("frame", ("neighbours",), [0, 0], "bad_value"),
    ("frame", ("neighbours",), [0, 7], "id_out_of_range"),
    ("frame", ("neighbours",), [True], "malformed"),
    ("frame", ("neighbours",), 3, "malformed"),
    # graph
    ("graph", ("n_robots",), 5, "bad_value"),  # != limits.n_robots
    ("graph", ("n_robots",), 0, "bad_value"),
    ("graph", ("edges",), [[1, 0]], "bad_value"),  # i < j
    ("graph", ("edges",), [[1, 1]], "bad_value"),
    ("graph", ("edges",), [[0, 1], [0, 1]], "bad_value"),
    ("graph", ("edges",), [[0, 2]], "bad_value"),  # robot 2 is not alive
    ("graph", ("edges",), [[0, 1, 3]], "malformed"),
    ("graph", ("edges",), [[0]], "malformed"),
    ("graph", ("edges",), [[0, 9]], "id_out_of_range"),
    ("graph", ("alive",), [0, 1, 3, 3], "bad_value"),
    ("graph", ("alive",), [0, 1, 3, 4], "id_out_of_range"),
    # estimate
    ("estimate", ("robot_id",), 4, "id_out_of_range"),
    ("estimate", ("pose",), np.zeros(2).tobytes(), "bad_value"),
    ("estimate", ("pose",), np.array([0.0, math.nan, 0.0]).tobytes(), "bad_value"),
    ("estimate", ("pose",), np.array([0.0, 0.0, 7.0]).tobytes(), "bad_value"),
    ("estimate", ("covariance",), np.eye(3).ravel()[:8].tobytes(), "bad_value"),
    ("estimate", ("covariance",), np.arange(9.0).tobytes(), "bad_value"),  # not symmetric
    ("estimate", ("covariance",), (-np.eye(3)).tobytes(), "bad_value"),  # negative variance
    ("estimate", ("covariance",), np.full(9, math.inf).tobytes(), "bad_value"),
    ("estimate", ("fused_probs",), np.array([0.5, 0.5]).tobytes(), "bad_value"),
    ("estimate", ("fused_owners",), [0, 0], "bad_value"),
    ("estimate", ("fused_owners",), [5], "id_out_of_range"),
    ("estimate", ("counters",), {"Bad Name": 1}, "bad_value"),
    ("estimate", ("counters",), {"drops": -1}, "bad_value"),
    ("estimate", ("counters",), {"drops": True}, "malformed"),
    ("estimate", ("counters",), {"drops": 1.0}, "malformed"),
    ("estimate", ("counters",), [1, 2], "malformed"),
    ("estimate", ("counters",), {f"c{i}": 1 for i in range(65)}, "too_large"),
    (
        "estimate",
        ("own_probs",),
        np.array([0.5, 0.5]).tobytes(),
        "bad_value",
    ),  # != fused_probs length
    ("estimate", ("own_probs",), np.array([0.5, 0.6, -0.1]).tobytes(), "bad_value"),
    ("estimate", ("own_probs",), None, "malformed"),
    ("estimate", ("particles",), np.zeros(5).tobytes(), "bad_value"),  # not (N, 3)
    ("estimate", ("particles",), b"", "bad_value"),
    ("estimate", ("particles",), np.array([[0.0, math.nan, 0.0]]).tobytes(), "bad_value"),
    ("estimate", ("particles",), np.zeros((4097, 3)).tobytes(), "too_large"),
    ("estimate", ("particles",), [[0.0, 0.0, 0.0]], "malformed"),
    # world control
    ("world_control", ("action",), "explode", "bad_value"),
    ("world_control", ("reason",), None, "malformed"),
    ("world_control", ("reason",), "x" * 2000, "too_large"),
    # link command
    ("link_command", ("action",), "explode", "bad_value"),
    ("link_command", ("pairs",), [], "bad_value"),  # cut needs pairs
    ("link_command", ("pairs",), [[2, 2]], "bad_value"),
    ("link_command", ("pairs",), [[0, 1], [1, 0]], "bad_value"),  # same pair twice
    ("link_command", ("pairs",), [[0, 4]], "id_out_of_range"),
    ("link_command", ("groups",), [[0], [1]], "bad_value"),  # cut takes no groups
    ("link_command", ("at_step",), 0, "bad_value"),  # step 0 is made before any command
    ("link_command", ("at_step",), -3, "bad_value"),
    ("link_command", ("at_step",), 1.5, "malformed"),
    ("link_command", ("at_step",), True, "malformed"),
    # link reply
    ("link_reply", ("ok",), 1, "malformed"),
    ("link_reply", ("components",), [[0, 1], [1, 2]], "bad_value"),
    ("link_reply", ("components",), [[]], "bad_value"),
    ("link_reply", ("cut_pairs",), [[3, 1]], "bad_value"),
    ("link_reply", ("edges",), [[0, 4]], "id_out_of_range"),
    ("link_reply", ("applies_from_step",), -1, "bad_value"),
    ("link_reply", ("message",), "m" * 5000, "malformed"),  # over msgpack's string cap
]


@pytest.mark.parametrize("kind, path, value, reason", FIELD_CASES)
def test_field_rejections(kind, path, value, reason):
    data = mutated(samples.BUILDERS[kind](), path, value)
    assert reason_of(kind, data) == reason


@pytest.mark.parametrize(
    "kind, groups, pairs, reason",
    [
        ("partition", [[]], [], "bad_value"),  # an empty group
        ("partition", [[0, 1], [1, 2]], [], "bad_value"),  # overlap
        ("partition", [[0], [1]], [[0, 1]], "bad_value"),  # pairs with partition
        ("heal", [], [[0, 1]], "bad_value"),
        ("list", [[0], [1]], [], "bad_value"),
        ("partition", [[0], [5]], [], "id_out_of_range"),
    ],
)
def test_link_command_argument_rules(kind, groups, pairs, reason):
    wire = wire_of(samples.link_command())
    wire.update(action=kind, groups=groups, pairs=pairs)
    assert reason_of("link_command", msgpack.packb(wire)) == reason


def test_limits_tighten_the_caps():
    assert reason_of("gossip", encode(samples.gossip()), Limits(max_entries=1)) == "too_large"
    assert reason_of("frame", encode(samples.frame()), Limits(max_image_side_px=4)) == "too_large"
    assert reason_of("frame", encode(samples.frame()), Limits(max_message_bytes=64)) == "too_large"
    assert reason_of("frame", encode(samples.frame()), Limits(n_robots=1)) == "id_out_of_range"
    assert reason_of("gossip", encode(samples.gossip()), Limits(n_classes=4)) == "bad_value"
    assert decode("gossip", encode(samples.gossip()), Limits(max_entries=2)) == samples.gossip()


def test_probability_sum_tolerance():
    nearly = np.array([0.2, 0.3, 0.5 + 5e-7])
    assert decode(
        "gossip", mutated(samples.gossip(), ("entries", 0, "probs"), nearly.tobytes()), LIMITS
    )
    off = np.array([0.2, 0.3, 0.5 + 5e-6])
    assert (
        reason_of("gossip", mutated(samples.gossip(), ("entries", 0, "probs"), off.tobytes()))
        == "bad_value"
    )


def test_biggest_allowed_frame_round_trips_under_the_size_cap():
    big = samples.frame(image=np.full((256, 256, 3), 7, np.uint8))
    assert decode("frame", encode(big)) == big
    with pytest.raises(ProtocolError) as caught:
        samples.frame(image=np.zeros((257, 10, 3), np.uint8))
    assert caught.value.reason == "too_large"


# ---------------------------------------------------------------------- construction-side errors
@pytest.mark.parametrize(
    "build, changes, reason",
    [
        (samples.frame, dict(image=np.zeros((4, 5, 3), np.float32)), "malformed"),
        (samples.frame, dict(image=np.zeros((4, 5), np.uint8)), "bad_value"),
        (samples.frame, dict(image=np.zeros((0, 5, 3), np.uint8)), "bad_value"),
        (samples.frame, dict(robot_id=True), "malformed"),
        (samples.frame, dict(robot_id=256), "id_out_of_range"),
        (samples.frame, dict(swarm_id="Upper"), "bad_value"),
        (samples.frame, dict(swarm_id="x" * 33), "bad_value"),
        (samples.frame, dict(swarm_id="a/b"), "bad_value"),
        (samples.frame, dict(step=np.float64(1.0)), "malformed"),
        (samples.frame, dict(yaw_rad=math.pi + 1e-6), "bad_value"),
        (samples.entry, dict(probs=np.array([True, False])), "malformed"),
        (samples.entry, dict(probs=[[0.5], [0.5]]), "bad_value"),
        (samples.entry, dict(probs=["a", "b"]), "malformed"),
        (samples.gossip, dict(entries=("not an entry",)), "malformed"),
        (samples.gossip, dict(done="yes"), "malformed"),
        (samples.estimate, dict(covariance=np.eye(2)), "bad_value"),
        (samples.estimate, dict(counters={"x": 1.5}), "malformed"),
        (samples.world_control, dict(action="pause"), "bad_value"),
    ],
)
def test_constructor_rejections(build, changes, reason):
    with pytest.raises(ProtocolError) as caught:
        build(**changes)
    assert caught.value.reason == reason


def test_yaw_at_plus_minus_pi_is_accepted():
    assert samples.frame(yaw_rad=math.pi).yaw_rad == math.pi
    assert samples.entry(yaw_rad=-math.pi).yaw_rad == -math.pi


# ----------------------------------------------------------------------------------------- keys
def test_key_table():
    keys = SwarmKeys("demo-1")
    assert keys.frame(3) == "swarm/demo-1/frame/3"
    assert keys.gossip(0) == "swarm/demo-1/gossip/0"
    assert keys.graph() == "swarm/demo-1/graph"
    assert keys.estimate(12) == "swarm/demo-1/estimate/12"
    assert keys.link_control() == "swarm/demo-1/control/link"
    assert keys.world_control() == "swarm/demo-1/control/world"
    assert keys.alive_agent(4) == "swarm/demo-1/alive/agent/4"
    assert keys.alive_world() == "swarm/demo-1/alive/world"
    assert keys.all_frames() == "swarm/demo-1/frame/*"
    assert keys.all_gossip() == "swarm/demo-1/gossip/*"
    assert keys.all_estimates() == "swarm/demo-1/estimate/*"
    assert keys.all_alive_agents() == "swarm/demo-1/alive/agent/*"
    assert keys.all_alive() == "swarm/demo-1/alive/**"
    assert keys.everything() == "swarm/demo-1/**"
    assert keys.hears(3, 12) == "swarm/demo-1/alive/hears/3/12"
    assert keys.hearers_of(3) == "swarm/demo-1/alive/hears/3/*"
    assert keys.heard_by(12) == "swarm/demo-1/alive/hears/*/12"


def test_hears_keys_parse_back_and_bad_ones_are_refused():
    keys = SwarmKeys("demo")
    assert keys.hears_from_key(keys.hears(7, 0)) == (7, 0)
    assert keys.hears_from_key("swarm/demo/alive/hears/2/1", n_robots=3) == (2, 1)
    for key, reason in [
        ("swarm/demo/alive/hears/3/1", "id_out_of_range"),  # n_robots = 3
        ("swarm/demo/alive/hears/1", "malformed"),
        ("swarm/demo/alive/hears/1/2/3", "malformed"),
        ("swarm/demo/alive/hears/01/2", "malformed"),
        ("swarm/demo/alive/hears/a/2", "malformed"),
        ("swarm/demo/alive/agent/1", "malformed"),
        ("swarm/other/alive/hears/1/2", "wrong_swarm"),
        (None, "malformed"),
    ]:
        with pytest.raises(ProtocolError) as caught:
            keys.hears_from_key(key, n_robots=3)
        assert caught.value.reason == reason, key


@pytest.mark.parametrize("step", [0, 1, 255, 256, 2**31, 2**32 - 1])
def test_step_attachment_round_trips(step):
    assert attachment_step(step_attachment(step)) == step


@pytest.mark.parametrize("attachment", [None, b"", b"\x01\x02\x03", b"12345", "abcd", 7])
def test_a_bad_attachment_has_no_step(attachment):
    assert attachment_step(attachment) is None


def test_two_swarms_never_share_a_key():
    a, b = SwarmKeys("a"), SwarmKeys("b")
    assert a.gossip(1) != b.gossip(1)
    with pytest.raises(ProtocolError) as caught:
        a.parse(b.gossip(1))
    assert caught.value.reason == "wrong_swarm"


def test_parse_keys_back():
    keys = SwarmKeys("demo")
    assert keys.parse("swarm/demo/gossip/7") == ("gossip", 7)
    assert keys.parse("swarm/demo/alive/agent/0") == ("alive/agent", 0)
    assert keys.parse("swarm/demo/graph") == ("graph", None)
    assert keys.parse("swarm/demo/control/link") == ("control/link", None)
    assert keys.robot_id_from_key(keys.estimate(2), "estimate", n_robots=3) == 2
    for name in ("frame", "gossip", "estimate", "alive_agent"):
        key = getattr(keys, name)(5)
        assert keys.parse(key)[1] == 5


@pytest.mark.parametrize(
    "key, reason",
    [
        ("swarm/demo/frame/01", "malformed"),
        ("swarm/demo/frame/-1", "malformed"),
        ("swarm/demo/frame/x", "malformed"),
        ("swarm/demo/frame/", "malformed"),
        ("swarm/demo/frame/*", "malformed"),
        ("swarm/demo/frame/1/2", "malformed"),
        ("swarm/demo/bogus/1", "malformed"),
        ("swarm/demo/graph/1", "malformed"),
        ("other/demo/graph", "malformed"),
        ("swarm/demo", "malformed"),
        ("swarm/other/graph", "wrong_swarm"),
        ("swarm/demo/estimate/3", "id_out_of_range"),  # n_robots = 3
        ("swarm/demo/estimate/999", "id_out_of_range"),
        ("swarm/demo/estimate/1000", "malformed"),  # more digits than any id
        (b"swarm/demo/graph", "malformed"),
    ],
)
def test_bad_keys(key, reason):
    with pytest.raises(ProtocolError) as caught:
        SwarmKeys("demo").parse(key, n_robots=3)
    assert caught.value.reason == reason


def test_robot_id_from_key_checks_topic():
    keys = SwarmKeys("demo")
    with pytest.raises(ProtocolError, match="not a 'frame' key"):
        keys.robot_id_from_key(keys.gossip(1), "frame")
    with pytest.raises(ValueError, match="carries no robot id"):
        keys.robot_id_from_key(keys.graph(), "graph")


@pytest.mark.parametrize("swarm_id", ["", "Demo", "a b", "a/b", "a*", "x" * 33, 5, None])
def test_bad_swarm_ids(swarm_id):
    with pytest.raises(ProtocolError) as caught:
        SwarmKeys(swarm_id)
    assert caught.value.reason == "bad_value"


@pytest.mark.parametrize("robot_id", [-1, 256, True, 1.0, "1"])
def test_key_builders_reject_bad_ids(robot_id):
    with pytest.raises(ProtocolError):
        SwarmKeys("demo").frame(robot_id)


def test_key_builders_accept_numpy_ints():
    assert SwarmKeys("demo").frame(np.int64(2)) == "swarm/demo/frame/2"


def test_readme_and_module_docstring_show_the_same_key_table():
    def rows(text: str) -> list[str]:
        return [
            re.sub(r"\s+", " ", line.strip())
            for line in text.splitlines()
            if line.strip().startswith("| ``swarm/")
        ]

    readme = (Path(protocol.__file__).parent / "README.md").read_text()
    from protocol import keys as keys_module

    assert rows(readme) == rows(keys_module.__doc__)
    assert len(rows(readme)) == 9


def test_link_command_one_group_and_at_step_round_trip():
    one = LinkCommand(samples.SWARM, "partition", groups=[[0]], at_step=50)
    assert one.groups == ((0,),) and one.at_step == 50
    assert decode(LinkCommand, encode(one)) == one
    now = LinkCommand(samples.SWARM, "heal")
    assert now.at_step is None and decode(LinkCommand, encode(now)).at_step is None
    with pytest.raises(ProtocolError, match="list"):
        LinkCommand(samples.SWARM, "list", at_step=3)


# ---- belief summaries (schema 2) ---------------------------------------------------------------
def _gossip_bytes_with_belief(values) -> bytes:
    wire = wire_of(samples.gossip())
    wire["entries"][1]["belief"] = np.asarray(values, dtype="<f8").tobytes()
    return msgpack.packb(wire, use_bin_type=True)


@pytest.mark.parametrize(
    "values, what",
    [
        ([np.nan, 0.0, 1.0, 0.0, 0.0, 1.0, 0.5], "NaN position"),
        ([1.0, 2.0, np.inf, 0.0, 0.0, 1.0, 0.5], "infinite variance"),
        ([1.0, 2.0, -1.0, 0.0, 0.0, 1.0, 0.5], "negative variance"),
        ([1.0, 2.0, 1.0, 0.3, 0.1, 1.0, 0.5], "non-symmetric covariance"),
        ([1.0, 2.0, 1.0, 2.0, 2.0, 1.0, 0.5], "not positive semi-definite"),
        ([1.0, 2.0, 1.0, 0.0, 0.0, 1.0, 1.5], "confidence above 1"),
        ([1.0, 2.0, 1.0, 0.0, 0.0, 1.0, -0.1], "negative confidence"),
        ([1e9, 2.0, 1.0, 0.0, 0.0, 1.0, 0.5], "absurd position"),
        ([1.0, 2.0, 1e7, 0.0, 0.0, 1.0, 0.5], "absurd variance"),
        ([1.0, 2.0, 1.0, 0.0, 0.0, 1.0], "six floats"),
    ],
)
def test_bad_belief_is_rejected_at_decode_with_its_reason(values, what):
    with pytest.raises(ProtocolError) as error:
        decode("gossip", _gossip_bytes_with_belief(values), LIMITS)
    assert error.value.reason == "bad_belief", what


def test_belief_off_the_receivers_map_is_rejected():
    limits = Limits(
        swarm_id=samples.SWARM,
        n_robots=samples.N_ROBOTS,
        n_classes=samples.N_CLASSES,
        map_bounds=(-10.0, -10.0, 130.0, 130.0),
    )
    # (12, -3) is on it
    assert decode("gossip", encode(samples.gossip()), limits) == samples.gossip()
    with pytest.raises(ProtocolError) as error:
        decode("gossip", _gossip_bytes_with_belief([200.0, 5.0, 1.0, 0.0, 0.0, 1.0, 0.5]), limits)
    assert error.value.reason == "bad_belief"


def test_estimate_status_must_be_known():
    with pytest.raises(ProtocolError) as error:
        samples.estimate(status="confused")
    assert error.value.reason == "bad_value"
    wire = wire_of(samples.estimate())
    wire["status"] = "sleeping"
    with pytest.raises(ProtocolError):
        decode("estimate", msgpack.packb(wire, use_bin_type=True), LIMITS)
