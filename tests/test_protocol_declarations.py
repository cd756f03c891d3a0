"""One declaration per wire message: what is derived from protocol/messages.py really is.

- protocol/README.md's field table is the one `field_table()` generates (``python
  tests/test_protocol_declarations.py --write`` rewrites it);
- a message declared here, in the test, gets construction checks, wire types, encode/decode and
  limit checks with nothing else written (what adding a field or a message costs);
- the in-process types deploy/runtime/wire_convert.py converts carry the wire's field names.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, ClassVar

import msgpack  # tests craft raw wire data
import numpy as np
import pytest

from agent.gossip import GossipEntry, GossipMessage
from agent.robot import Estimate
from protocol import (
    EstimateMsg,
    GossipEntryWire,
    GossipWire,
    Limits,
    ProtocolError,
    SensorFrame,
    codec,
    fields,
)
from protocol.messages import MESSAGE_TYPES, _Message, field_table, message
from world.env import Observation

README = Path(__file__).resolve().parents[1] / "protocol" / "README.md"
BEGIN, END = "<!-- fields: generated from protocol/messages.py -->", "<!-- end of fields -->"


def readme_with_table(text: str) -> str:
    before, rest = text.split(BEGIN)
    _, after = rest.split(END)
    return before + BEGIN + "\n" + "\n".join(field_table()) + "\n" + END + after


def test_readme_field_table_is_generated_from_the_declarations():
    text = README.read_text(encoding="utf-8")
    assert text == readme_with_table(text), (
        "protocol/README.md is out of date: python tests/test_protocol_declarations.py --write"
    )
    for cls in (*MESSAGE_TYPES.values(), GossipEntryWire):
        row = next(line for line in field_table() if line.startswith(f"| `{cls.__name__}`"))
        assert [name for name, _ in cls.FIELDS] == [
            part.split("`")[1] for part in row.split("|")[2].split(";")
        ]


@message
class _Probe(_Message):
    """A message declared only here: a step, a yaw, a vector and an optional belief."""

    KIND: ClassVar[str] = "probe"
    swarm_id: Annotated[str, fields.SwarmId()]
    step: Annotated[int, fields.Step()]
    yaw_rad: Annotated[float, fields.Yaw()]
    probs: Annotated[np.ndarray, fields.Probs()]
    belief: Annotated[np.ndarray | None, fields.Belief()] = None


@pytest.fixture
def probe_kind(monkeypatch):
    monkeypatch.setitem(MESSAGE_TYPES, "probe", _Probe)
    return "probe"


def test_a_new_declaration_gets_checks_wire_types_and_a_round_trip(probe_kind):
    assert _Probe.WIRE_TYPES == {
        "swarm_id": "str",
        "step": "int",
        "yaw_rad": "float",
        "probs": "bin",
        "belief": "bin?",
    }
    msg = _Probe("s", 3, 1.0, [0.25, 0.75])
    assert not msg.probs.flags.writeable and msg.probs.dtype == np.float64
    data = codec.encode(msg)
    assert msgpack.unpackb(data)["probs"] == np.array([0.25, 0.75], "<f8").tobytes()
    assert codec.decode(probe_kind, data) == msg
    for bad, reason in [
        (dict(step=-1), "bad_value"),
        (dict(yaw_rad=4.0), "bad_value"),
        (dict(probs=[0.5, 0.6]), "bad_value"),
        (dict(belief=[1.0] * 6), "bad_belief"),
    ]:
        with pytest.raises(ProtocolError) as caught:
            _Probe(**{"swarm_id": "s", "step": 3, "yaw_rad": 1.0, "probs": [0.5, 0.5], **bad})
        assert caught.value.reason == reason, bad
    wire = msgpack.unpackb(data)
    wire["yaw_rad"] = 1  # an int where the declaration says float
    with pytest.raises(ProtocolError) as caught:
        codec.decode(probe_kind, msgpack.packb(wire))
    assert caught.value.reason == "malformed"
    with pytest.raises(ProtocolError) as caught:
        codec.decode(probe_kind, data, Limits(n_classes=3))
    assert caught.value.reason == "bad_value"


def test_a_field_without_a_kind_is_refused_at_declaration():
    with pytest.raises(TypeError, match="Annotated"):

        @message
        class _Bad(_Message):
            KIND: ClassVar[str] = "bad"
            step: int


@pytest.mark.parametrize(
    "in_process, wire, given",
    [
        (Observation, SensorFrame, {"swarm_id"}),
        (GossipMessage, GossipWire, {"swarm_id"}),
        (GossipEntry, GossipEntryWire, set()),
        (Estimate, EstimateMsg, {"swarm_id", "counters", "particles"}),
    ],
)
def test_wire_convert_pairs_share_field_names(in_process, wire, given):
    """wire_convert matches fields by name: a wire field is the in-process one or given there."""
    ours = {f.name for f in dataclasses.fields(in_process)}
    theirs = {name for name, _ in wire.FIELDS}
    assert theirs - ours == given
    assert ours <= theirs


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/test_protocol_declarations.py --write")
    README.write_text(readme_with_table(README.read_text(encoding="utf-8")), encoding="utf-8")
