"""The swarm id: one segment of every key expression (``swarm/<swarm_id>/...``), checked everywhere
here.

Its own module so that protocol.limits (Limits.swarm_id) and protocol.keys (SwarmKeys) both use it
without importing each other.
"""

from __future__ import annotations

import re

from protocol.errors import ProtocolError

SWARM_ID_PATTERN = re.compile(r"[a-z0-9_-]{1,32}")


def check_swarm_id(swarm_id: object) -> str:
    """Return `swarm_id` if it matches ``[a-z0-9_-]{1,32}``, else raise
    ProtocolError('bad_value')."""
    if type(swarm_id) is not str or SWARM_ID_PATTERN.fullmatch(swarm_id) is None:
        raise ProtocolError("bad_value", f"swarm_id {swarm_id!r} must match [a-z0-9_-]{{1,32}}")
    return swarm_id
