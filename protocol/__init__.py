"""The one place that knows the wire: message types, validation, msgpack codec, key expressions.

`protocol.zenoh_config` (the only module here that imports zenoh) is imported explicitly.
The message types re-exported here are those listed in ``protocol.messages.__all__``.
"""

from protocol import messages
from protocol.codec import decode, encode
from protocol.errors import REASONS, ProtocolError
from protocol.ids import check_swarm_id
from protocol.keys import SwarmKeys, attachment_step, step_attachment
from protocol.limits import Limits
from protocol.messages import *  # noqa: F403  (SensorFrame, GossipWire, ...: one list, in messages.__all__)

__all__ = [
    "REASONS",
    "Limits",
    "ProtocolError",
    "SwarmKeys",
    "attachment_step",
    "check_swarm_id",
    "decode",
    "encode",
    "step_attachment",
]
__all__ += messages.__all__
