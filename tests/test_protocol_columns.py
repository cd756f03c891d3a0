"""A gossip message's entries are checked field by field over all entries (FieldKind.column) when
each passes; any doubt sends them record by record. Both ways must give the same message or the
same error: every case below is decoded both ways and compared."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_samples import BELIEF, N_CLASSES, N_ROBOTS, SWARM, entry, gossip

from protocol import GossipEntryWire, Limits, ProtocolError, decode, encode, messages
from protocol.messages import _PASSED_LIMITS

LIMITS = Limits(swarm_id=SWARM, n_robots=N_ROBOTS, n_classes=N_CLASSES)
ON_MAP = Limits(swarm_id=SWARM, n_robots=N_ROBOTS, n_classes=N_CLASSES, map_bounds=(0, -5, 20, 5))


def _wire(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _encoded(wire: dict) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def _outcome(data: bytes, limits: Limits, columns: bool):
    """('ok', message) or ('error', reason, message), decoded with or without the column path."""
    with pytest.MonkeyPatch.context() as patch:
        if columns:  # the samples' two entries take the column path too
            patch.setattr(messages, "COLUMN_MIN_RECORDS", 1)
        else:
            patch.setattr(GossipEntryWire, "many_from_wire", classmethod(lambda cls, r, lim: None))
        try:
            return ("ok", decode("gossip", data, limits))
        except ProtocolError as error:
            return ("error", error.reason, str(error))


def _same_both_ways(data: bytes, limits: Limits):
    by_column = _outcome(data, limits, columns=True)
    by_record = _outcome(data, limits, columns=False)
    assert by_column[0] == by_record[0], (by_column, by_record)
    if by_column[0] == "ok":
        assert by_column[1] == by_record[1]
        for a, b in zip(by_column[1].entries, by_record[1].entries):
            assert a.probs.dtype == b.probs.dtype and not a.probs.flags.writeable
            assert (a.belief is None) == (b.belief is None)
            assert a.belief is None or not a.belief.flags.writeable
            assert type(a.owner) is type(b.owner) is int and type(a.yaw_rad) is float
    else:
        assert by_column == by_record
    return by_column


def _set(wire: dict, index: int, field: str, value) -> bytes:
    wire["entries"][index][field] = value
    return _encoded(wire)


def _f8(*values: float) -> bytes:
    return np.array(values, dtype="<f8").tobytes()


def test_valid_entries_take_the_column_path_and_equal_the_record_path():
    data = encode(gossip())
    outcome = _same_both_ways(data, LIMITS)
    assert outcome[0] == "ok"
    assert all(e.__dict__[_PASSED_LIMITS] is LIMITS for e in outcome[1].entries)
    assert outcome[1] == gossip()
    # the message is what was sent, and a re-encode gives the same bytes
    assert encode(outcome[1]) == data


def test_few_entries_go_record_by_record_many_by_column_to_the_same_message():
    few = gossip()  # 2 entries: under COLUMN_MIN_RECORDS
    assert len(few.entries) < messages.COLUMN_MIN_RECORDS
    decoded = decode("gossip", encode(few), LIMITS)
    assert decoded == few and not any(e.passed_limits(LIMITS) for e in decoded.entries)
    assert N_ROBOTS >= messages.COLUMN_MIN_RECORDS
    many = gossip(
        entries=tuple(
            entry(owner=i, hops=int(i != 1), probs=np.array([0.1, 0.2, 0.7]), belief=BELIEF.copy())
            for i in range(messages.COLUMN_MIN_RECORDS)  # one per robot of the swarm
        )
    )
    decoded = decode("gossip", encode(many), LIMITS)
    assert decoded == many and all(e.passed_limits(LIMITS) for e in decoded.entries)


@pytest.mark.parametrize(
    "index, field, value, reason",
    [
        (0, "probs", _f8(0.2, math.nan, 0.8), "bad_value"),
        (0, "probs", _f8(0.2, math.inf, 0.8), "bad_value"),
        (1, "probs", _f8(0.5, 0.5 + 2e-6, 0.0), "bad_value"),  # sum over the tolerance
        (1, "probs", _f8(0.5, 0.5 + 7e-7, 0.0), None),  # within it, beyond half: record path
        (0, "probs", _f8(1.2, -0.2, 0.0), "bad_value"),
        (0, "probs", _f8(0.5, 0.5), "bad_value"),  # 2 classes, the limits say 3
        (0, "probs", b"\x00" * 7, "bad_value"),
        (0, "probs", b"", "bad_value"),
        (0, "hops", N_ROBOTS + 1, "bad_value"),
        (0, "hops", -1, "bad_value"),
        (0, "owner", N_ROBOTS, "id_out_of_range"),
        (0, "owner", 3, "bad_value"),  # two entries of owner 3
        (0, "yaw_rad", 3.5, "bad_value"),
        (0, "yaw_rad", math.nan, "bad_value"),
        (0, "yaw_rad", 1e308, "bad_value"),
        (1, "belief", _f8(12.0, -3.0, 1.5, 0.2, 0.3, 0.8, 0.9), "bad_belief"),  # not symmetric
        (1, "belief", _f8(12.0, -3.0, 1e200, 1e200, 1e200, 1e200, 0.9), "bad_belief"),  # overflow
        (1, "belief", _f8(12.0, -3.0, 1.5, 0.2, 0.2, 0.8, 1.5), "bad_belief"),
        (1, "belief", _f8(12.0, -3.0, 1.5, 0.2, 0.2, 0.8), "bad_belief"),  # 6 floats
        (1, "belief", _f8(1e8, -3.0, 1.5, 0.2, 0.2, 0.8, 0.9), "bad_belief"),
        (0, "belief", BELIEF.tobytes(), None),  # both entries with a summary
    ],
)
def test_one_bad_field_is_the_same_error_both_ways(index, field, value, reason):
    outcome = _same_both_ways(_set(_wire(gossip()), index, field, value), LIMITS)
    assert outcome[0] == ("ok" if reason is None else "error"), outcome
    if reason is not None:
        assert outcome[1] == reason


def test_a_summary_off_the_receivers_map_is_the_same_error_both_ways():
    wire = _wire(gossip())
    assert _same_both_ways(_encoded(wire), ON_MAP)[0] == "ok"  # x 12, y -3: on it
    off = _set(wire, 1, "belief", _f8(25.0, -3.0, 1.5, 0.2, 0.2, 0.8, 0.9))
    outcome = _same_both_ways(off, ON_MAP)
    assert outcome[:2] == ("error", "bad_belief") and "off the map" in outcome[2]


def test_records_checked_against_one_limits_are_checked_again_against_others():
    msg = decode("gossip", encode(gossip()), LIMITS)
    stricter = Limits(swarm_id=SWARM, n_robots=3, n_classes=N_CLASSES)  # owner 3 is out of range
    with pytest.raises(ProtocolError, match="id 3 not in"):
        msg.check_limits(stricter)
    msg.check_limits(LIMITS)
    assert entry().passed_limits(LIMITS) is False  # made by the constructor: never skipped


_unit = st.floats(0.0, 1.0)
_any_float = st.one_of(
    _unit, st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([-0.0, 1 + 6e-7])
)


@settings(max_examples=300, deadline=None)
@given(
    probs=st.lists(st.lists(_any_float, min_size=3, max_size=3), min_size=1, max_size=N_ROBOTS),
    beliefs=st.lists(st.one_of(st.none(), st.lists(_any_float, min_size=7, max_size=7))),
    hops=st.lists(st.integers(-1, N_ROBOTS + 1), min_size=N_ROBOTS, max_size=N_ROBOTS),
    normalise=st.booleans(),
)
def test_random_entries_give_the_same_outcome_both_ways(probs, beliefs, hops, normalise):
    wire = _wire(gossip())
    record = wire["entries"][0]
    entries = []
    for owner, vector in enumerate(probs):
        vector = np.array(vector)
        if normalise and np.isfinite(vector).all() and vector.sum() > 0:
            vector = vector / vector.sum()
        belief = beliefs[owner] if owner < len(beliefs) else None
        entries.append(
            {
                **record,
                "owner": owner,
                "hops": hops[owner],
                "probs": vector.astype("<f8").tobytes(),
                "belief": None if belief is None else np.array(belief, "<f8").tobytes(),
            }
        )
    wire["entries"] = entries
    _same_both_ways(_encoded(wire), ON_MAP)
