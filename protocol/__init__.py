"""The one place that knows the wire: message types, validation, msgpack codec, key expressions.

`protocol.zenoh_config` (the only module here that imports zenoh) is imported explicitly.
"""
from protocol.codec import decode, encode
from protocol.errors import REASONS, ProtocolError
from protocol.keys import SwarmKeys, check_swarm_id
from protocol.limits import Limits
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
)

__all__ = [
    "decode", "encode", "REASONS", "ProtocolError", "SwarmKeys", "check_swarm_id", "Limits", "MESSAGE_TYPES",
    "SCHEMA_VERSION", "EstimateMsg", "GossipEntryWire", "GossipWire", "GraphUpdate", "LinkCommand", "LinkReply",
    "SensorFrame", "WorldControl",
]
